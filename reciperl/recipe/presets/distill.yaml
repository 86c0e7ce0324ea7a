extends: dagger
description: "Teacher-student distillation (as in Kaufmann et al. 2020's drone racing and rsl_rl): the student acts from round 0 (DAgger with beta = 0), the privileged teacher labels every visited state from its own observation group (imitation.expert_obs), MSE on the actions; set network.actor_obs to the student's sensor groups"
imitation: {loss: mse, expert_round: false, beta: constant, beta_value: 0.0, learner_actions: deterministic, rounds: 20}
