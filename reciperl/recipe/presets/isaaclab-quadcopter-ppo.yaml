description: "IsaacLab Isaac-Quadcopter-Direct-v0 with rsl_rl PPO: 4096 x 24, 5 x 4 minibatches, KL-adaptive lr 5e-4, 64-64 ELU"
objective: {kind: clip, clip_eps: 0.2}
advantage: {kind: gae, lam: 0.95, truncation: current_value}
value: {loss: clipped, clip_eps: 0.2, coef: 1.0, half: false, optimizer: joint}
update: {epochs: 5, minibatches: 4, shuffle: once}
code_level: {obs_norm: false, adv_norm: batch, grad_clip: 1.0, grad_clip_scope: per_module, entropy_coef: 0.0}
noise: {std_mode: learned, std_init: 1.0}
lr: {lr: 5.0e-4, schedule: kl_adaptive, kl_variant: rsl_rl, kl_target: 0.01}
optimizer: {kind: adam, eps: 1.0e-8}
network: {hidden: [64, 64], activation: elu, init: kaiming_uniform}
rollout: {num_envs: 4096, steps_per_env: 24, gamma: 0.99}
train: {total_steps: 19660800, eval_episodes: 32}
