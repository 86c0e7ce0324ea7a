extends: npg
description: "TRPO (Schulman et al. 2015): natural-gradient direction with a backtracking line search on surrogate and KL"
trust_region: {kind: trpo, delta: 0.01, max_backtracks: 15, backtrack_ratio: 0.8, accept_kl_ratio: 1.5}
