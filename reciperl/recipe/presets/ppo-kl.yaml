extends: ppo
description: "PPO-penalty (Schulman et al. 2017 section 4): surrogate minus adaptive-beta KL penalty, no clipping"
objective: {kind: kl_penalty, kl_beta: 1.0, kl_target: 0.01}
