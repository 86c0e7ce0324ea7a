extends: cleanrl-ppo
description: "CleanRL ppo_continuous_action.py (parity, bug included): 1 x 2048, 10 x 32, learned std, truncation as termination"
code_level: {entropy_coef: 0.0, obs_norm: true, obs_norm_clip: 10.0, reward_scale: true, reward_clip: 10.0}
noise: {std_mode: learned, std_init: 1.0}
update: {epochs: 10, minibatches: 32}
lr: {lr: 3.0e-4, schedule: linear}
rollout: {num_envs: 1, steps_per_env: 2048}
train: {total_steps: 1000000}
