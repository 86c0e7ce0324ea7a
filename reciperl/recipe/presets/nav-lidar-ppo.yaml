extends: thesis-nav-ppo
description: "LiDAR spike navigation sized for a CPU: thesis-nav-ppo with a flat shared MLP 256-128-64 ELU over the 19 + 144 observation values (the thesis CNN + 512-256-128 trains at ~0.85k samples/s on one core, this at ~10k) and initial std 1 instead of e^0.5"
network: {encoder: flat, hidden: [256, 128, 64]}
noise: {std_init: 1.0}
train: {total_steps: 10000000, eval_every: 40, checkpoint_every: 40, eval_episodes: 64}
