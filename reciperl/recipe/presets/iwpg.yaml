description: "Importance-weighted policy gradient (The Successful Ingredients of Policy Gradient Algorithms): M full-batch steps on exp(logp - logp_old) A, separate value net"
objective: {kind: iwpg}
advantage: {kind: gae, lam: 0.95}
value: {optimizer: separate, lr: 1.0e-3, epochs: 5, minibatches: 16}
update: {epochs: 10, minibatches: 1}
code_level: {obs_norm: true, adv_norm: batch}
lr: {lr: 1.0e-3, schedule: linear}
network: {init: kaiming_uniform}
rollout: {num_envs: 8, steps_per_env: 256}
