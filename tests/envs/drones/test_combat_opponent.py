"""The single-agent combat views' ``opponent`` option: a trained checkpoint, population or self-play run
as the fixed other side (how a best-response attacker is trained against a final defender)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from reciperl_test_data import combat_policy_state

from reciperl.envs.drones.combat import (
    OBS_DIM,
    STATE_DIM,
    CombatConfig,
    defender_controller,
    egocentric_from_state,
    make_combat_attacker,
    make_combat_defender,
)
from reciperl.envs.registry import env_kwargs
from reciperl.io.checkpoint import save_checkpoint
from reciperl.policies import policy_from_state
from reciperl.selfplay.population import Population

ENV = "reciperl/Combat-v0"



def _state(seed: int, obs_dim: int = STATE_DIM, side: str = "defender") -> dict:
    return combat_policy_state(seed, obs_dim, ENV, side)


def _opponent_actions(env, obs_env) -> torch.Tensor:  # noqa: ANN001
    with torch.no_grad():
        return env.opponent(obs_env)


def test_default_opponent_is_the_script_and_builtin_names_it():
    env = make_combat_attacker(4)
    obs = env.reset(seed=0)
    assert env.opponent is defender_controller
    named = make_combat_attacker(4, opponent="builtin:combat-defender")
    named.reset(seed=0)
    assert torch.equal(_opponent_actions(named, named._opp_obs), defender_controller(env._opp_obs))
    assert obs.shape == (4, STATE_DIM)


def test_population_opponent_is_its_latest_member(tmp_path: Path):
    pop = Population(tmp_path / "defender" / "population", "defender", ENV)
    for k in range(3):
        pop.add_checkpoint(_state(k), step=(k + 1) * 1000)
    env = make_combat_attacker(6, opponent=str(tmp_path))  # a self-play run directory
    env.reset(seed=1)
    last = policy_from_state(_state(2), None)
    got = _opponent_actions(env, env._opp_obs)
    assert torch.allclose(got, last(env._opp_obs))
    first = policy_from_state(_state(0), None)
    assert not torch.allclose(got, first(env._opp_obs))
    # stepping plays the loaded defender, not the script
    obs, rew, te, tr, _ = env.step(torch.zeros(6, 4))
    assert obs.shape == (6, STATE_DIM) and rew.shape == (6,)


def test_egocentric_policy_gets_its_own_layout_in_a_state_env(tmp_path: Path):
    ck = tmp_path / "ego.pt"
    save_checkpoint(_state(5, obs_dim=OBS_DIM), ck)
    env = make_combat_attacker(5, opponent=str(ck))
    env.reset(seed=2)
    pol = policy_from_state(_state(5, obs_dim=OBS_DIM), None)
    want = pol(egocentric_from_state(env._opp_obs, "defender"))
    assert torch.allclose(_opponent_actions(env, env._opp_obs), want)


def test_the_defender_view_takes_a_trained_attacker(tmp_path: Path):
    ck = tmp_path / "att.pt"
    save_checkpoint(_state(7, side="attacker"), ck)
    env = make_combat_defender(3, config=CombatConfig(), opponent=str(ck))
    env.reset(seed=0)
    pol = policy_from_state(_state(7, side="attacker"), None)
    assert torch.allclose(_opponent_actions(env, env._opp_obs), pol(env._opp_obs))


def test_bad_opponents_are_one_clear_line(tmp_path: Path):
    with pytest.raises(ValueError, match="no such population"):
        make_combat_attacker(2, opponent=str(tmp_path / "missing"))
    ck = tmp_path / "att.pt"
    save_checkpoint(_state(1, side="attacker"), ck)
    with pytest.raises(ValueError, match="attacker checkpoint, not a defender"):
        make_combat_attacker(2, opponent=str(ck))  # the attacker's view needs a defender


def test_opponent_is_a_recipe_env_option():
    assert env_kwargs("reciperl/CombatAttacker-v0", {"opponent": "scripted"}) == {"opponent": "scripted"}


def test_a_policy_object_is_the_opponent_as_given_and_none_is_the_script():
    def still(obs: torch.Tensor) -> torch.Tensor:
        return torch.zeros(obs.shape[0], 4)

    env = make_combat_attacker(3, opponent=still)
    env.reset(seed=0)
    assert env.opponent is still
    assert make_combat_attacker(3, opponent=None).opponent is defender_controller
    with pytest.raises(TypeError, match="opponent must be a policy"):
        make_combat_attacker(2, opponent=3)  # type: ignore[arg-type]


def test_the_string_form_is_resolved_by_the_registered_resolver(tmp_path: Path):
    from reciperl.envs.options import EnvOptionError, register_option_resolver
    from reciperl.selfplay.opponent_spec import resolve_opponent

    seen = {}

    def fake(spec: str, side: str, env) -> object:  # noqa: ANN001
        seen.update(spec=spec, side=side, observation=env.observation)
        return defender_controller

    old = register_option_resolver("opponent", fake)
    try:
        assert old is resolve_opponent  # `import reciperl` registered the self-play resolver
        make_combat_attacker(2, opponent=tmp_path / "run")  # a path goes the string way
        assert seen == {"spec": str(tmp_path / "run"), "side": "defender", "observation": "state"}
        register_option_resolver("opponent", None)
        with pytest.raises(EnvOptionError, match="no resolver turns a string env.opponent into an object"):
            make_combat_attacker(2, opponent="runs/x")
        assert make_combat_attacker(2).opponent is defender_controller  # the default needs no resolver
    finally:
        register_option_resolver("opponent", old)
