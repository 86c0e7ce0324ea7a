# Seed 001, Exp. D baseline: tuned PPO (sipga-ppo), grid lr x M, 4 seeds.
name: sipga-exp-d-ppo
description: "Exp. D: PPO baseline, grid lr x M, 4 seeds"
base: sipga-ppo
envs: [HalfCheetah-v5, Hopper-v5, Ant-v5, Walker2d-v5, Humanoid-v5, Reacher-v5, Pusher-v5]
seeds: 4
steps: 10000000
eval_episodes: 32
grid:
  lr.lr: [1.0e-4, 2.5e-4, 5.0e-4, 1.0e-3]
  update.epochs: [10, 20, 40, 80]
