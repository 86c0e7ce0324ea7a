extends: thesis-nav-ppo
description: "Camera spike navigation (reciperl/NavSpikesCamera-v0, 80x80 RGB): thesis-nav-ppo with a small camera CNN (16 8x8/4, 32 4x4/2, 32 3x3/2, ReLU: 1152 features) and 128 envs, the rendering being the costly part on a CPU"
network: {encoder: cnn, cnn_filters: [16, 32, 32], cnn_kernels: [8, 4, 3], cnn_strides: [4, 2, 2]}
rollout: {num_envs: 128, steps_per_env: 24}
code_level: {obs_norm: false}
