# Seed 001, Exp. B (section 5.2), second-order half: NPG and TRPO x estimator, grid over the KL
# radius delta (the study's nine values), 4 seeds.
# Analyse: reciperl sweep analyze studies/sipga-exp-b-natural.yaml --exp b \
#   --row trust_region.kind --col advantage.kind --cell trust_region.delta
name: sipga-exp-b-natural
description: "Exp. B: NPG / TRPO x plain / GAE / V-trace, grid over delta, 4 seeds"
base: sipga-npg
envs: [HalfCheetah-v5, Hopper-v5, Ant-v5, Walker2d-v5, Humanoid-v5, Reacher-v5, Pusher-v5]
seeds: 4
steps: 10000000
eval_episodes: 32
grid:
  trust_region.kind: [natural, trpo]
  advantage.kind: [td, gae, vtrace]
  trust_region.delta: [0.001, 0.0025, 0.005, 0.0075, 0.01, 0.025, 0.05, 0.075, 0.1]
