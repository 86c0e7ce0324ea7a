# Seed 001, Exp. D (section 5.4): the minimal setup — IWPG + obs standardisation + LR annealing + GAE
# (+ reward scaling on locomotion), Kaiming init, RMSprop or Adam — grid lr x M, 4 seeds; compare with
# sipga-exp-d-ppo.yaml and sipga-exp-d-trpo.yaml (best cell of each by mean(J) - std(J)).
name: sipga-exp-d
description: "Exp. D: the minimal setup, grid lr x M x optimiser, 4 seeds"
base: sipga-iwpg
envs: [HalfCheetah-v5, Hopper-v5, Ant-v5, Walker2d-v5, Humanoid-v5, Reacher-v5, Pusher-v5]
seeds: 4
steps: 10000000
eval_episodes: 32
grid:
  optimizer.kind: [adam, rmsprop]
  lr.lr: [1.0e-4, 2.5e-4, 5.0e-4, 1.0e-3]
  update.epochs: [10, 20, 40, 80]
overrides:
  advantage.kind: gae
  lr.schedule: linear
  code_level.obs_norm: true
  code_level.reward_scale: true
  network.init: kaiming_uniform
