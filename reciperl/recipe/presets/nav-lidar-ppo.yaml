extends: thesis-nav-ppo
description: "LiDAR spike navigation sized for a CPU: thesis-nav-ppo's PPO and eq. 4.2 observation with a flat MLP 256-128-64 ELU over the 19 + 144 observation values (the thesis CNN + 512-256-128 trains ~13x slower per sample on a CPU), initial std 1 instead of e^0.5, and separate actor and critic networks without value normalisation: with the thesis's shared trunk every run we made settled into hovering at the start, while separate networks reach 73 % success on seed 1 at 2e7 steps (BENCHMARKS.md)"
network: {encoder: flat, hidden: [256, 128, 64], shared: false}
code_level: {value_norm: false}
noise: {std_init: 1.0}
train: {total_steps: 20000000, eval_every: 40, checkpoint_every: 40, eval_episodes: 64}
