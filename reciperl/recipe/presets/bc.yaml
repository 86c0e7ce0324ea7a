description: "Behaviour cloning (An Introduction to Deep Reinforcement and Imitation Learning): negative log-likelihood of the expert's actions on its own episodes, 64-64 tanh policy, Adam 1e-3, minibatches of 64, up to 1000 epochs with early stopping after 100 without improvement on held-out episodes (its one fit must be long: with a patience of 20 the hover controller's clone stopped after 105 epochs and settled 0.19 m from every goal, with 100 it settles 2 mm off; BENCHMARKS.md, hover); the observation normaliser's std floored at 1 (it scales wide features down but never magnifies one that barely varies in the expert's states: BENCHMARKS.md, hover)"
imitation: {algorithm: bc, loss: nll, epochs: 1000, batch_size: 64, val_fraction: 0.2, patience: 100, episodes_per_round: 1, eval_episodes: 10}
network: {hidden: [64, 64], activation: tanh}
code_level: {obs_norm: true, obs_norm_std_floor: 1.0}
lr: {lr: 1.0e-3, schedule: constant}
optimizer: {kind: adam, eps: 1.0e-8}
rollout: {num_envs: 4, steps_per_env: 1}
update: {epochs: 1, minibatches: 1}
train: {learner: imitation, eval_episodes: 50}
