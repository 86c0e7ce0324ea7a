description: "PPO (Schulman et al. 2017): clipped surrogate, GAE(0.95), 10 epochs x 4 minibatches, correct truncation bootstrapping"
objective: {kind: clip, clip_eps: 0.2}
advantage: {kind: gae, lam: 0.95}
value: {loss: mse, coef: 0.5, optimizer: joint}
update: {epochs: 10, minibatches: 4}
code_level: {obs_norm: true, adv_norm: minibatch, grad_clip: 0.5, entropy_coef: 0.0}
lr: {lr: 3.0e-4, schedule: linear}
optimizer: {kind: adam, eps: 1.0e-5}
rollout: {num_envs: 8, steps_per_env: 256}
