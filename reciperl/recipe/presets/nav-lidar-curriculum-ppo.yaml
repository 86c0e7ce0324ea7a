extends: nav-lidar-ppo
description: "LiDAR spike navigation meant to learn on every seed (beyond the thesis): nav-lidar-ppo plus a progress reward of 1 per metre closed to the goal and a crash-penalty curriculum, -10 until 8e6 env steps and then linear to -40 at 1.6e7, for 3e7 steps. The progress term gets the drone off the start; the small penalty first lets it learn to fly across, the larger one later makes a careful flight worth more than a fast one that crashes half the time (BENCHMARKS.md, navigation on every seed)"
env: {progress_reward_scale: 1.0, crash_penalty_final: -40.0, crash_penalty_ramp_start: 8000000, crash_penalty_ramp_steps: 8000000}
train: {total_steps: 30000000}
