"""The distillation view of spike navigation: privileged and LiDAR groups in one observation, and a
teacher on one group labelling a student on the other."""

import gymnasium as gym
import numpy as np
import torch

from reciperl.envs.registry import make_vec_env
from reciperl.experts.base import Expert


def test_both_groups_equal_the_single_sensor_envs_step_for_step():
    both, priv, lidar = (make_vec_env(i, 4) for i in ("reciperl/NavSpikesDistill-v0", "reciperl/NavSpikes-v0",
                                                       "reciperl/NavSpikesLidar-v0"))
    L = both.obs_layout
    o, po, lo = both.reset(seed=3), priv.reset(seed=3), lidar.reset(seed=3)
    a = torch.randn(10, 4, 4, generator=torch.Generator().manual_seed(0)).clamp(-1, 1)
    for t in range(10):
        assert torch.equal(o[:, L["privileged"]], po)
        assert torch.equal(torch.cat((o[:, L["base"]], o[:, L["lidar"]]), 1), lo)
        o, po, lo = both.step(a[t])[0], priv.step(a[t])[0], lidar.step(a[t])[0]


def test_a_privileged_teacher_labels_a_lidar_student():
    from reciperl.imitation.run import ImitationRun
    from reciperl.recipe import load_recipe

    w = torch.randn(43, 4, generator=torch.Generator().manual_seed(1)) * 0.01
    teacher = Expert(lambda x: (x @ w).clamp(-1, 1), "teacher", gym.spaces.Box(-np.inf, np.inf, (43,), np.float32),
                     gym.spaces.Box(-1, 1, (4,), np.float32))
    r = load_recipe("distill", ["rollout.num_envs=2", "imitation.rounds=0", "imitation.epochs=1", "imitation.eval_episodes=1",
                                "imitation.label_budget=64", "network.actor_obs=[base,lidar]", "imitation.expert_obs=privileged",
                                "network.hidden=[16]"])
    run = ImitationRun(r, "reciperl/NavSpikesDistill-v0", teacher)
    run.learn()
    d = run.dataset
    assert len(d) == 64 and not bool(d.expert_acted.any())  # the student acts from round 0
    L = run.env.obs_layout
    assert torch.equal(d.expert_actions, teacher(d.obs[:, L["privileged"]]))
    assert run.model.actor_trunk[0].in_features == 19 + 144  # the student reads the LiDAR and the base only


def test_the_nav_distill_preset_is_a_lidar_student_of_the_privileged_group():
    from reciperl.imitation.run import ImitationRun
    from reciperl.recipe import load_recipe

    r = load_recipe("nav-distill")
    assert (r.network.actor_obs, r.imitation.expert_obs) == (("base", "lidar"), "privileged")
    assert (r.imitation.beta, r.imitation.beta_value, r.imitation.expert_round, r.imitation.loss) == ("constant", 0.0, False, "mse")
    assert r.network.hidden == (256, 128, 64) and r.network.activation == "elu"  # nav-lidar-ppo's actor
    w = torch.randn(43, 4, generator=torch.Generator().manual_seed(2)) * 0.01
    teacher = Expert(lambda x: (x @ w).clamp(-1, 1), "teacher", gym.spaces.Box(-np.inf, np.inf, (43,), np.float32),
                     gym.spaces.Box(-1, 1, (4,), np.float32))
    tiny = load_recipe("nav-distill", ["rollout.num_envs=2", "imitation.rounds=0", "imitation.epochs=1",
                                       "imitation.eval_episodes=1", "imitation.label_budget=32"])
    run = ImitationRun(tiny, "reciperl/NavSpikesDistill-v0", teacher)
    run.learn()
    assert len(run.dataset) == 32 and run.model.actor_trunk[0].in_features == 19 + 144
