# Seed 001, Exp. D baseline: tuned TRPO (sipga-trpo), grid over delta, 4 seeds.
name: sipga-exp-d-trpo
description: "Exp. D: TRPO baseline, grid over delta, 4 seeds"
base: sipga-trpo
envs: [HalfCheetah-v5, Hopper-v5, Ant-v5, Walker2d-v5, Humanoid-v5, Reacher-v5, Pusher-v5]
seeds: 4
steps: 10000000
eval_episodes: 32
grid:
  trust_region.delta: [0.001, 0.0025, 0.005, 0.0075, 0.01, 0.025, 0.05, 0.075, 0.1]
