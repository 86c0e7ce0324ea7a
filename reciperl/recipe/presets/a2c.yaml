description: "A2C (Mnih et al. 2016, synchronous): short n-step rollouts, vanilla policy gradient with a joint critic"
objective: {kind: vanilla}
advantage: {kind: gae, lam: 1.0}
value: {optimizer: joint, coef: 0.5}
update: {epochs: 1, minibatches: 1}
code_level: {obs_norm: true, adv_norm: batch, grad_clip: 0.5, entropy_coef: 0.0}
lr: {lr: 1.0e-3, schedule: linear}
optimizer: {kind: adam, eps: 1.0e-5}
rollout: {num_envs: 16, steps_per_env: 32}
