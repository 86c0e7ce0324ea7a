extends: sipga-iwpg
description: "ESC as in the sipga paper code: IWPG stopped once the whole-batch analytic KL exceeds 0.01"
trust_region: {kind: early_stop, target_kl: 0.01, scope: step, kl_estimator: analytic}
