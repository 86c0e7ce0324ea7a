description: "PPO as in the sipga paper code: 32000-sample batches, M=80 full-batch clipped steps, separate value net"
objective: {kind: clip, clip_eps: 0.2}
advantage: {kind: gae, lam: 0.95, truncation: final_obs}
value: {loss: mse, optimizer: separate, lr: 1.0e-3, epochs: 5, minibatches: 16}
update: {epochs: 80, minibatches: 1}
code_level: {obs_norm: true, adv_norm: none, reward_scale: true, reward_clip: 10.0, grad_clip: 0.0, grad_clip_scope: policy, entropy_coef: 0.0}
noise: {std_mode: fixed, std_init: 0.5}
lr: {lr: 3.0e-4, schedule: linear}
optimizer: {kind: adam, eps: 1.0e-8}
network: {hidden: [64, 64], activation: tanh, init: kaiming_uniform, shared: false}
rollout: {num_envs: 1, steps_per_env: 32000, gamma: 0.99}
train: {total_steps: 10000000, eval_episodes: 32}
