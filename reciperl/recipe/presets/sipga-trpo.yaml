extends: sipga-npg
description: "TRPO as in the sipga paper code: NPG direction, 15 backtracks x0.8, accept at KL <= 1.5 delta"
trust_region: {kind: trpo, max_backtracks: 15, backtrack_ratio: 0.8, accept_kl_ratio: 1.5}
