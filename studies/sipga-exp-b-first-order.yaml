# Seed 001, Exp. B (section 5.2), first-order half: objective (IWPG, PPO) x early stopping (none, ESC)
# x estimator (plain, GAE, V-trace), grid lr x M, 4 seeds; the best cell by max(mean - std).
# Analyse: reciperl sweep analyze studies/sipga-exp-b-first-order.yaml --exp b \
#   --row trust_region.kind --col advantage.kind --cell lr.lr update.epochs   (and --row objective.kind)
name: sipga-exp-b-first-order
description: "Exp. B: IWPG / ESC / PPO x plain / GAE / V-trace, grid lr x M, 4 seeds"
base: sipga-iwpg
envs: [HalfCheetah-v5, Hopper-v5, Ant-v5, Walker2d-v5, Humanoid-v5, Reacher-v5, Pusher-v5]
seeds: 4
steps: 10000000
eval_episodes: 32
grid:
  objective.kind: [iwpg, clip]
  trust_region.kind: [none, early_stop]
  advantage.kind: [td, gae, vtrace]
  lr.lr: [1.0e-4, 2.5e-4, 5.0e-4, 1.0e-3]
  update.epochs: [10, 20, 40, 80]
