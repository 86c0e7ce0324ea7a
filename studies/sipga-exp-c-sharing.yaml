# Seed 001, Exp. C (section 5.3): structural ingredient 'sharing' on the minimal setup (IWPG + obs
# standardisation + LR annealing + GAE); results as CDFs over the 16 grid cells x 4 seeds = 64 runs
# per configuration. (The paper scales SGD's learning rate by 10; give SGD its own lr grid if needed.)
# Analyse: reciperl sweep analyze studies/sipga-exp-c-sharing.yaml --exp c --group network.shared --match lr.lr update.epochs
name: sipga-exp-c-sharing
description: "Exp. C: sharing, CDF over lr x M x 4 seeds"
base: sipga-iwpg
envs: [HalfCheetah-v5, Hopper-v5, Ant-v5, Walker2d-v5, Humanoid-v5, Reacher-v5, Pusher-v5]
seeds: 4
steps: 10000000
eval_episodes: 32
grid:
  network.shared: [false, true]
  lr.lr: [1.0e-4, 2.5e-4, 5.0e-4, 1.0e-3]
  update.epochs: [10, 20, 40, 80]
overrides:
  advantage.kind: gae
  lr.schedule: linear
