extends: distill
description: "Spike-navigation distillation: a privileged teacher (nav-teacher-ppo, trained on reciperl/NavSpikes-v0) labels every state a LiDAR student reaches on reciperl/NavSpikesDistill-v0; the student is nav-lidar-ppo's 256-128-64 ELU actor over the eq. 4.2 base and the 144 LiDAR values, 128 envs, 20 rounds of one whole episode per env, MSE on the actions, 10 epochs per fit with early stopping"
network: {hidden: [256, 128, 64], activation: elu, actor_obs: [base, lidar]}
imitation: {expert_obs: privileged, rounds: 20, epochs: 10, patience: 2, batch_size: 1024, eval_episodes: 64}
rollout: {num_envs: 128}
train: {eval_episodes: 64}
