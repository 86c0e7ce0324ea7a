extends: bc
description: "DAgger (Ross, Gordon & Bagnell 2011): round 0 the expert's episodes, then 10 rounds of the learner acting (beta_1 = 1 then 0), every visited state labelled by the expert, refit on the aggregate with warm start; the best round on validation return is the policy"
imitation: {algorithm: dagger, rounds: 10, beta: first, learner_actions: sample, warm_start: true}
