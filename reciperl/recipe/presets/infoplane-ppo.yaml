description: "PPO of Table II of Analysis of the Information Plane for Deep Reinforcement Learning Using Proximal Policy Optimization (SB3 defaults on CartPole): 2048 steps, batch 64, 10 epochs, 32-32 tanh"
objective: {kind: clip, clip_eps: 0.2}
advantage: {kind: gae, lam: 0.95, truncation: final_obs}
value: {loss: mse, coef: 0.5, half: false, optimizer: joint}
update: {epochs: 10, minibatches: 0, minibatch_size: 64, shuffle: each_epoch}
code_level: {obs_norm: false, adv_norm: minibatch, grad_clip: 0.5, grad_clip_scope: global, entropy_coef: 0.0}
lr: {lr: 3.0e-4, schedule: constant}
optimizer: {kind: adam, eps: 1.0e-5}
network: {hidden: [32, 32], activation: tanh, init: orthogonal, hidden_gain: 1.4142135623730951, policy_head_gain: 0.01, value_head_gain: 1.0}
rollout: {num_envs: 1, steps_per_env: 2048, gamma: 0.99}
train: {total_steps: 100000}
