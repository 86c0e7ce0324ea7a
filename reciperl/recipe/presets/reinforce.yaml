description: "REINFORCE (Williams 1992) with a learned baseline: Monte-Carlo returns, one vanilla policy-gradient step per batch"
objective: {kind: vanilla}
advantage: {kind: mc, baseline: true}
value: {optimizer: separate, lr: 1.0e-3, epochs: 5, minibatches: 8}
update: {epochs: 1, minibatches: 1}
code_level: {obs_norm: true, adv_norm: batch}
lr: {lr: 3.0e-3, schedule: constant}
rollout: {num_envs: 8, steps_per_env: 512}
