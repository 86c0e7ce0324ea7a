# The self-play experiment of chapter 5 of "Autonomous Drone Control: A Reinforcement Learning
# Approach" (Hansen) at the scale of a 2-core CPU: IPPO (pool_prob 0) against S-IPPO (pool_prob 0.2,
# the defender's pool), 4 seeds each = 8 runs. Each run: 256 envs x 16 steps, 20 chunks of 512,000
# env steps (>= 4 whole 500-step episodes per env per chunk, so successive checkpoints differ),
# 1.024e7 env steps; both sides' policies join their populations at every chunk end and play 32
# yardstick episodes against the scripted opponents. Measured on this 2-core machine with two runs
# side by side (--workers 2, one torch thread each): ~6.3k env steps/s per run, ~27 min per run,
# ~2 h for all 8.
#   reciperl sweep run studies/thesis-selfplay-reduced.yaml --workers 2
#   reciperl sweep resume studies/thesis-selfplay-reduced.yaml --workers 2   # after an interruption
name: thesis-selfplay-reduced
description: "IPPO vs S-IPPO on reciperl/Combat-v0, 20 chunks x 512k steps, 4 seeds"
base: ippo
envs: [reciperl/Combat-v0]
seeds: 4
steps: 10240000
eval_episodes: 32
checkpoint_every: 25
grid:
  multiagent.pool_prob: [0.0, 0.2]
overrides:
  rollout: {num_envs: 256}
  multiagent.chunk_steps: 512000
