description: "Spike navigation with PPO as in chapter 4 of the thesis Autonomous Drone Control: A Reinforcement Learning Approach (Hansen): the eq. 4.2 observation (world position, quaternion, target, world velocities, projected gravity, sensor), one shared trunk with policy and value heads, LiDAR CNN (32 4x4/2, 64 3x3/2, 64 3x3/2, ReLU) + MLP 512-256-128 ELU, observation and value normalisers (IsaacLab's skrl PPO template), log std 0.5 in [-20, 2], KL-adaptive lr 5e-4 (threshold 0.016), GAE 0.95, clip 0.2, entropy 1e-4, 24 steps x 5 epochs; channels-last convolutions (1.2x the update speed of nn.Conv2d on a CPU, 1.3x with 2 threads: benchmarks/cnn_speed.py); the template's fixed reward factor (0.01) has no recipe field and is not applied"
objective: {kind: clip, clip_eps: 0.2}
advantage: {kind: gae, lam: 0.95}
value: {loss: clipped, clip_eps: 0.2, coef: 1.0, half: false, optimizer: joint}
update: {epochs: 5, minibatches: 4, shuffle: each_epoch}
code_level: {obs_norm: true, value_norm: true, adv_norm: batch, grad_clip: 1.0, grad_clip_scope: global, entropy_coef: 1.0e-4}
noise: {std_mode: learned, std_init: 1.6487212707, log_std_min: -20.0, log_std_max: 2.0}
lr: {lr: 5.0e-4, schedule: kl_adaptive, kl_variant: skrl, kl_target: 0.016}
optimizer: {kind: adam, eps: 1.0e-8}
network: {shared: true, hidden: [512, 256, 128], activation: elu, init: kaiming_uniform, encoder: cnn,
          cnn_filters: [32, 64, 64], cnn_kernels: [4, 3, 3], cnn_strides: [2, 2, 2], cnn_activation: relu,
          cnn_impl: channels_last}
rollout: {num_envs: 1024, steps_per_env: 24, gamma: 0.99}
train: {total_steps: 30000000, eval_episodes: 64, eval_every: 50, checkpoint_every: 50}
env: {observation: thesis}
