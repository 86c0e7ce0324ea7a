description: "rsl_rl PPO (parity): 5 epochs x 4 minibatches on one permutation, clipped value loss x1, KL-adaptive LR, bootstrap V(s_t) at time-outs"
objective: {kind: clip, clip_eps: 0.2}
advantage: {kind: gae, lam: 0.95, truncation: current_value}
value: {loss: clipped, clip_eps: 0.2, coef: 1.0, half: false, optimizer: joint}
update: {epochs: 5, minibatches: 4, shuffle: once}
code_level: {obs_norm: false, obs_norm_eps: 0.01, adv_norm: batch, grad_clip: 1.0, grad_clip_scope: per_module, entropy_coef: 0.01}
noise: {std_mode: learned, std_init: 1.0}
lr: {lr: 1.0e-3, schedule: kl_adaptive, kl_variant: rsl_rl, kl_target: 0.01}
optimizer: {kind: adam, eps: 1.0e-8}
network: {hidden: [256, 256, 256], activation: elu, init: kaiming_uniform}
rollout: {num_envs: 4096, steps_per_env: 24, gamma: 0.99}
train: {total_steps: 50000000}
