# Reduced Exp. A on one machine: CartPole-v1, IWPG + plain advantages, six code-level toggles (noise
# annealing is left out: CartPole's actions are discrete, there is no std to anneal),
# grid lr x M (2 x 2), 16 draws per cell = 64 runs of 100k steps with 8 x 256 batches.
name: reduced-exp-a-cartpole
description: "Reduced Exp. A (CartPole-v1): code-level ingredient impact on IWPG + plain advantages"
base: sipga-iwpg
envs: [CartPole-v1]
seeds: 1
steps: 100000
eval_episodes: 32
grid:
  lr.lr: [3.0e-4, 1.0e-3]
  update.epochs: [10, 20]
runs_per_cell: 16
toggle_seed: 0
toggles:
  - code_level.obs_norm
  - {key: code_level.adv_norm, on: batch, off: none}
  - code_level.reward_scale
  - {name: gradient_scaling, on: {code_level.grad_clip: 0.5, code_level.grad_clip_scope: policy}, off: {code_level.grad_clip: 0.0, code_level.grad_clip_scope: policy}}
  - {name: entropy_bonus, on: {code_level.entropy_coef: 0.01}, off: {code_level.entropy_coef: 0.0}}
  - {name: lr_annealing, on: {lr.schedule: linear}, off: {lr.schedule: constant}}
overrides:
  advantage.kind: td
  rollout: {num_envs: 8, steps_per_env: 256}
  value: {epochs: 2, minibatches: 4}
