extends: iwpg
description: "IWPG with KL early stopping (ESC of The Successful Ingredients of Policy Gradient Algorithms): stop this iteration's policy steps once KL(old||new) > target over the batch"
trust_region: {kind: early_stop, target_kl: 0.01, scope: step, kl_estimator: analytic}
update: {epochs: 80, minibatches: 1}
