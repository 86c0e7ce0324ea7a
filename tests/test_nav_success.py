"""benchmarks/nav_success.py: what a crash was, on hand-made positions."""

import torch

from benchmarks.nav_success import CAUSES, crash_causes
from reciperl.envs.drones.nav import NavConfig


def test_crash_causes_follow_the_envs_termination_tests():
    c = NavConfig()  # z in [0.1, 2.0], x in [-5, 5], y in [-3.5, 3.5]
    pos = torch.tensor([[0.3, 0.0, 1.0],  # inside every bound: the spike
                        [0.0, 0.0, 0.05],  # below z_min
                        [0.0, 0.0, 2.1],  # above z_max
                        [5.2, 0.0, 1.0],  # beyond arena_x
                        [0.0, -3.6, 1.0],  # beyond arena_y
                        [6.0, 0.0, 0.0],  # the ground is tested before the box
                        [float("nan"), 0.0, 1.0]])
    got = [CAUSES[i] for i in crash_causes(pos, c).tolist()]
    assert got == ["spike", "ground", "ceiling", "arena", "arena", "ground", "non-finite"]
