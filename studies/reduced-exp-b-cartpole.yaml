# Reduced Exp. B on one machine: CartPole-v1, (IWPG, PPO) x (no early stop, ESC) x (plain, GAE,
# V-trace), lr in {3e-4, 1e-3}, M = 10, 2 seeds = 48 runs of 30k steps.
name: reduced-exp-b-cartpole
description: "Reduced Exp. B (CartPole-v1): first-order trust regions x estimators"
base: sipga-iwpg
envs: [CartPole-v1]
seeds: 2
steps: 30000
eval_episodes: 32
grid:
  objective.kind: [iwpg, clip]
  trust_region.kind: [none, early_stop]
  advantage.kind: [td, gae, vtrace]
  lr.lr: [3.0e-4, 1.0e-3]
overrides:
  update.epochs: 10
  rollout: {num_envs: 8, steps_per_env: 256}
  value: {epochs: 2, minibatches: 4}
