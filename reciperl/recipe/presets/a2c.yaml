description: "A2C (Mnih et al. 2016, synchronous): short n-step rollouts, one vanilla policy-gradient step per batch, critic on its own optimiser"
# The critic has its own small optimiser: in a joint loss with a global gradient clip the critic's
# large squared-error gradient dominates the norm and shrinks the policy step (measured on CartPole).
objective: {kind: vanilla}
advantage: {kind: gae, lam: 1.0}
value: {optimizer: separate, lr: 1.0e-3, epochs: 2, minibatches: 4}
update: {epochs: 1, minibatches: 1}
code_level: {obs_norm: true, adv_norm: batch, grad_clip: 0.5, grad_clip_scope: policy, entropy_coef: 0.0}
lr: {lr: 5.0e-3, schedule: linear}
optimizer: {kind: adam, eps: 1.0e-5}
rollout: {num_envs: 8, steps_per_env: 128}
