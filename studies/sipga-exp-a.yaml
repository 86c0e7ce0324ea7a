# Seed 001, Exp. A (section 5.1): impact of the seven code-level ingredients.
# IWPG with plain (TD) advantages; each ingredient switched on with probability 1/2 per run (seeded,
# recorded per run); grid lr x M; 16 runs per cell = 256 runs per environment; 1e7 steps, batch 32000.
# Analyse: reciperl sweep analyze studies/sipga-exp-a.yaml --exp a
# One machine: reciperl sweep run studies/sipga-exp-a.yaml --scale 0.01 (1e5 steps, 1 run per cell);
# note --scale shrinks steps and runs per cell, not the 32000-sample batch: add rollout overrides too.
name: sipga-exp-a
description: "Exp. A: code-level ingredient impact on IWPG + plain advantages (paper scale, MuJoCo v5)"
base: sipga-iwpg
envs: [HalfCheetah-v5, Hopper-v5, Ant-v5, Walker2d-v5, Humanoid-v5, Reacher-v5, Pusher-v5]
seeds: 1
steps: 10000000
eval_episodes: 32
grid:
  lr.lr: [1.0e-4, 2.5e-4, 5.0e-4, 1.0e-3]
  update.epochs: [10, 20, 40, 80]
runs_per_cell: 16
toggle_p: 0.5
toggle_seed: 0
toggles:
  - code_level.obs_norm
  - {key: code_level.adv_norm, on: batch, off: none}
  - code_level.reward_scale
  - {name: gradient_scaling, on: {code_level.grad_clip: 0.5, code_level.grad_clip_scope: policy}, off: {code_level.grad_clip: 0.0, code_level.grad_clip_scope: policy}}
  - {name: entropy_bonus, on: {code_level.entropy_coef: 0.01}, off: {code_level.entropy_coef: 0.0}}
  - {name: noise_annealing, on: {noise.std_mode: annealed, noise.std_init: 0.5, noise.std_final: 0.2}, off: {noise.std_mode: fixed, noise.std_init: 0.5, noise.std_final: 0.2}}
  - {name: lr_annealing, on: {lr.schedule: linear}, off: {lr.schedule: constant}}
overrides:
  advantage.kind: td
