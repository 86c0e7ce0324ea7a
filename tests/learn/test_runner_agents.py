"""The Runner over a dict of learners: a multi-agent env with one side learning against a fixed policy
equals the single-agent fixed-opponent view of the same game, and impossible set-ups are one line."""

import pytest
import torch

from reciperl.envs.drones.combat import BatchedCombat, defender_controller
from reciperl.envs.multiagent import FixedOpponentEnv
from reciperl.learn.learner import Learner
from reciperl.learn.runner import FixedOpponents, Runner
from reciperl.recipe.registry import load_recipe

R = load_recipe("ippo", ["rollout.num_envs=4", "rollout.steps_per_env=8", "network.hidden=[16]", "update.epochs=2"])


def _learner(space, act, seed=0):
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    return Learner(R, space, act, 4, generator=g)


def test_one_side_learning_in_the_dict_env_equals_the_fixed_opponent_view():
    multi = BatchedCombat(4)
    a = _learner(multi.observation_space("attacker"), multi.action_space("attacker"))
    dict_run = Runner(multi, {"attacker": a}, opponents=FixedOpponents({"defender": defender_controller}), total_steps=96)
    dict_run.learn()
    view = FixedOpponentEnv(BatchedCombat(4), "attacker", defender_controller)
    b = _learner(view.single_observation_space, view.single_action_space)
    single_run = Runner(view, b, total_steps=96)
    single_run.learn()
    assert dict_run.iteration == single_run.iteration == 3
    sa, sb = a.model.state_dict(), b.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)  # the same game, the same learner: the same weights
    stats = dict_run.iterate()
    assert "attacker/losses/policy" in stats and "defender/charts/paused" not in stats


def test_an_agent_nobody_plays_and_a_wrong_learner_are_one_line():
    multi = BatchedCombat(4)
    a = _learner(multi.observation_space("attacker"), multi.action_space("attacker"))
    run = Runner(multi, {"attacker": a}, total_steps=32)  # nobody plays the defender
    with pytest.raises(ValueError, match="no learner and no opponent policy plays 'defender'"):
        run.learn()
    with pytest.raises(ValueError, match="which reciperl/Combat-v0 does not have; its agents: attacker, defender"):
        Runner(BatchedCombat(4), {"pilot": a}, env_id="reciperl/Combat-v0")
    with pytest.raises(ValueError, match="takes one learner, not 2"):
        view = FixedOpponentEnv(BatchedCombat(4), "attacker", defender_controller)
        Runner(view, {"x": a, "y": a})
    with pytest.raises(AttributeError, match=r"one learner per agent \(attacker\)|use runner.learners"):
        Runner(multi, {"attacker": a, "defender": a}).learner
