extends: ppo
description: "Warm-started PPO (ours, not a paper's recipe): DAgger rounds from the expert (round 0 the expert's episodes, then 3 rounds of the learner acting, every visited state labelled) fit the actor, 4 rollouts of the imitated policy pre-fit the critic on their returns, then PPO trains from the imitated actor; the expert is given with expert= (Python) or --expert (CLI)"
train: {learner: warm_start}
imitation: {algorithm: dagger, rounds: 3, beta: first, epochs: 30, batch_size: 64, val_fraction: 0.2, patience: 10, eval_episodes: 10, value_prefit: 4}
