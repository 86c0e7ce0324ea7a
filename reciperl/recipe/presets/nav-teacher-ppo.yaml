extends: nav-lidar-ppo
description: "The privileged teacher of spike-navigation distillation (nav-distill): nav-lidar-ppo trained on reciperl/NavSpikes-v0, whose sensor block is the nearest spikes in the body-yaw frame instead of the LiDAR, for 3e7 steps"
train: {total_steps: 30000000}
