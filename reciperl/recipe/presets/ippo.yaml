description: "IPPO for the combat task as in chapter 5 of the thesis Autonomous Drone Control: A Reinforcement Learning Approach (Hansen), eqs. 15-18 (de Witt et al. 2020, Is Independent Learning All You Need in the StarCraft Multi-Agent Challenge?): one learner per side, no parameter sharing, actor and critic each on the side's own observation (the 35-value global state, env observation=state); GAE, clipped surrogate 0.2, clipped value loss, critic coefficient 1.0, entropy 0.001, orthogonal init gain sqrt(2) (heads 0.01 / 1.0), MLP 256-128 ELU, state-independent log std, advantages standardised per rollout, KL-adaptive lr with threshold 0.008. What the thesis leaves open follows IsaacLab's skrl IPPO template (isaaclab_tasks direct/cart_double_pendulum agents/skrl_ippo_cfg.yaml): 16 rollout steps, 8 learning epochs x 1 minibatch, lr 3e-4 (skrl KLAdaptiveLR), gamma 0.99, lambda 0.95, value clip 0.2, grad norm 1.0, RunningStandardScaler on observations (clip 5) and value targets; its value_loss_scale 2.0 and entropy 0.0 give way to the thesis's 1.0 and 0.001, and time-outs bootstrap V(final obs) where its time_limit_bootstrap is false. Scale as the thesis: 1000 envs, chunks of 1e7 steps, 1e9 steps"
objective: {kind: clip, clip_eps: 0.2}
advantage: {kind: gae, lam: 0.95, truncation: final_obs}
value: {loss: clipped, clip_eps: 0.2, coef: 1.0, half: false, optimizer: joint}
update: {epochs: 8, minibatches: 1, shuffle: each_epoch}
code_level: {obs_norm: true, obs_norm_clip: 5.0, value_norm: true, adv_norm: batch, grad_clip: 1.0, grad_clip_scope: global, entropy_coef: 0.001}
noise: {std_mode: learned, std_init: 1.0, log_std_min: -20.0, log_std_max: 2.0}
lr: {lr: 3.0e-4, schedule: kl_adaptive, kl_variant: skrl, kl_target: 0.008}
optimizer: {kind: adam, eps: 1.0e-8}
network: {shared: false, hidden: [256, 128], activation: elu, init: orthogonal, hidden_gain: 1.4142135623730951,
          policy_head_gain: 0.01, value_head_gain: 1.0, actor_obs: [], critic_obs: []}
rollout: {num_envs: 1000, steps_per_env: 16, gamma: 0.99}
train: {total_steps: 1000000000, checkpoint_every: 50}
multiagent: {chunk_steps: 10000000, pool_prob: 0.0, pool_sides: defender, pool_envs_fraction: 0.0, eval_episodes: 32}
env: {observation: state}
