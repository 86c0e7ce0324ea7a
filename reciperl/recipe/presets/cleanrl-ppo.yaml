description: "CleanRL ppo.py (parity, bug included): 4 x 128, 4 x 4 minibatches, clipped value loss, truncation treated as termination"
objective: {kind: clip, clip_eps: 0.2}
advantage: {kind: gae, lam: 0.95, truncation: terminal}
value: {loss: clipped, clip_eps: 0.2, coef: 0.5, half: true, optimizer: joint}
update: {epochs: 4, minibatches: 4, shuffle: each_epoch}
code_level: {obs_norm: false, adv_norm: minibatch, grad_clip: 0.5, grad_clip_scope: global, entropy_coef: 0.01}
lr: {lr: 2.5e-4, schedule: linear}
optimizer: {kind: adam, eps: 1.0e-5}
network: {hidden: [64, 64], activation: tanh, init: orthogonal, policy_head_gain: 0.01, value_head_gain: 1.0}
rollout: {num_envs: 4, steps_per_env: 128, gamma: 0.99}
train: {total_steps: 500000}
