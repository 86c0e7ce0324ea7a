extends: iwpg
description: "Natural policy gradient (Kakade 2001): CG on the damped Fisher-vector product, step to KL radius delta, no line search"
trust_region: {kind: natural, delta: 0.01, cg_iters: 10, damping: 0.1, fvp_subsample: 4}
update: {epochs: 1, minibatches: 1}
lr: {schedule: constant}
