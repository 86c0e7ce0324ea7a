"""StackedPolicies: batched forwards equal each policy's own deterministic action on its envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from reciperl.envs.drones.combat import BatchedCombat, CombatConfig, defender_controller, egocentric_from_state
from reciperl.experts import builtin_expert
from reciperl.learn.learner import build_model
from reciperl.policies import TrainedPolicy
from reciperl.recipe.registry import load_recipe
from reciperl.selfplay.stacked import StackedPolicies, choose_adapter

ACT = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)



def _policy(seed: int, obs_dim: int = 35, hidden=(16, 8), activation: str = "elu", action=ACT) -> TrainedPolicy:
    recipe = load_recipe("ppo", {"network.hidden": hidden, "network.activation": activation})
    obs = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    torch.manual_seed(seed)
    model = build_model(recipe, obs, action)
    with torch.no_grad():
        model.actor_head.weight.normal_(0, 0.5)  # the init's 0.01 gain makes every action ~0
        model.actor_head.bias.normal_(0, 0.1)
    g = torch.Generator().manual_seed(seed)
    model.obs_norm.update(torch.randn(64, obs_dim, generator=g) * (1 + seed) + seed)  # distinct statistics
    return TrainedPolicy(model, obs, action)


def _states(n: int, seed: int = 0) -> torch.Tensor:
    env = BatchedCombat(n)
    env.evaluation = True
    env.reset(seed=seed)
    a = torch.zeros(n, 4)
    for _ in range(3):
        env.step({"attacker": a, "defender": a})
    return env.state()


def _reference(policies, obs, member, adapt=lambda p, x: x):
    out = torch.zeros(obs.shape[0], 4)
    for e in range(obs.shape[0]):
        k = int(member[e])
        if k >= 0:
            out[e] = policies[k](adapt(policies[k], obs[e:e + 1]))[0]
    return out


def test_stacked_equals_each_policy_on_its_envs():
    pols = [_policy(s) for s in range(4)] + [_policy(9, hidden=(12,), activation="tanh"), builtin_expert("combat-defender")]
    st = StackedPolicies(pols, "defender")
    assert [len(g.members) for g in st.groups] == [4, 1, 1]  # one stack, another architecture, the script
    obs = _states(53)
    member = torch.randint(-1, len(pols), (53,), generator=torch.Generator().manual_seed(1))
    got = st(obs, member)
    want = _reference(pols, obs, member)
    torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-6)
    assert (got[member < 0] == 0).all()
    # one member everywhere, and members without envs
    for k in (0, 3):
        m = torch.full((7,), k)
        torch.testing.assert_close(st(obs[:7], m), pols[k](obs[:7]), atol=1e-6, rtol=1e-6)


def test_scripted_group_is_the_controller():
    st = StackedPolicies([builtin_expert("combat-defender")], "defender")
    obs = _states(9)
    torch.testing.assert_close(st(obs, torch.zeros(9, dtype=torch.long)), defender_controller(obs))


def test_egocentric_policy_gets_its_view_of_the_state():
    pols = [_policy(s, obs_dim=21) for s in range(3)] + [_policy(5)]
    st = StackedPolicies(pols, "attacker", env_observation="state")
    assert st.adapters == ["egocentric", "egocentric", "egocentric", "obs"] and not st.needs_state
    obs = _states(20)
    member = torch.arange(20) % 4
    want = _reference(pols, obs, member, lambda p, x: egocentric_from_state(x, "attacker") if p.observation_dim == 21 else x)
    torch.testing.assert_close(st(obs, member), want, atol=1e-6, rtol=1e-6)


def test_state_policy_in_an_egocentric_env_reads_the_global_state():
    env = BatchedCombat(6, config=CombatConfig(observation="egocentric"))
    env.evaluation = True
    obs = env.reset(seed=3)["defender"]
    pols = [_policy(1), _policy(2, obs_dim=21)]
    st = StackedPolicies(pols, "defender", env_observation="egocentric")
    assert st.adapters == ["state", "obs"] and st.needs_state
    member = torch.tensor([0, 1, 0, 1, 1, 0])
    state = env.state()
    got = st(obs, member, state)
    for e in range(6):
        x = state[e:e + 1] if member[e] == 0 else obs[e:e + 1]
        torch.testing.assert_close(got[e], pols[int(member[e])](x)[0], atol=1e-6, rtol=1e-6)
    with pytest.raises(ValueError, match="global state"):
        st(obs, member)


def test_unprovided_observation_layout_is_refused():
    with pytest.raises(ValueError, match=r"takes 17-value observations.*no adapter") as e:
        StackedPolicies([_policy(0), _policy(1, obs_dim=17)], "attacker", names=["a", "b"])
    assert str(e.value).startswith("b takes") and "\n" not in str(e.value)
    assert choose_adapter((56,), "state") == ("egocentric+state", 56)


def test_categorical_argmax_and_bfloat16():
    disc = gym.spaces.Discrete(3)
    pols = [_policy(s, action=disc) for s in range(3)]
    st = StackedPolicies(pols, "attacker")
    obs = _states(12)
    member = torch.arange(12) % 3
    got = st(obs, member)
    want = torch.stack([pols[int(member[e])](obs[e:e + 1])[0] for e in range(12)])
    assert got.dtype == torch.long and torch.equal(got, want)
    cont = [_policy(s) for s in range(3)]
    approx = StackedPolicies(cont, "attacker", precision="bfloat16")(obs, member)
    exact = StackedPolicies(cont, "attacker")(obs, member)
    assert approx.dtype == torch.float32 and (approx - exact).abs().max() < 0.05


def test_assigned_rows_obs_dim_and_one_architecture():
    pols = [_policy(s) for s in range(5)] + [_policy(9, hidden=(12,), activation="tanh"), builtin_expert("combat-defender")]
    st = StackedPolicies(pols, "defender")
    obs = _states(17)
    member = torch.tensor([4, -1, 0, 6, 4, 5, 0, 4, -1, 6, 0, 5, 4, 4, 0, 0, 6])  # members 1-3 play no env
    st.assign(member)
    got = st(obs)  # the fixed assignment: the stack gathers members 0 and 4 only
    torch.testing.assert_close(got, st(obs, member), atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(got, _reference(pols, obs, member), atol=1e-6, rtol=1e-6)
    assert (got[member < 0] == 0).all()
    with pytest.raises(RuntimeError, match="assign"):
        StackedPolicies(pols, "defender")(obs)
    # obs_dim: the observation as given (no adapter); legacy numerics (baddbmm, F.elu) equal up to rounding
    ego = [_policy(s, obs_dim=21) for s in range(3)]
    x = egocentric_from_state(obs, "defender")
    st21 = StackedPolicies(ego, "defender", obs_dim=21, one_architecture=True, legacy_numerics=True)
    assert st21.adapters == ["obs"] * 3
    m = torch.arange(17) % 3
    torch.testing.assert_close(st21(x, m), _reference(ego, x, m), atol=1e-6, rtol=1e-6)
    with pytest.raises(ValueError, match="b takes 21-value observations, not the 35-value"):
        StackedPolicies([pols[0], ego[0]], "defender", obs_dim=35, names=["a", "b"])
    # one architecture among the trained policies; a scripted controller stays a group of its own (an anchor)
    mixed = StackedPolicies(pols[:1] + pols[-1:], "defender", one_architecture=True)
    m2 = torch.arange(17) % 2
    torch.testing.assert_close(mixed(obs, m2), _reference(pols[:1] + pols[-1:], obs, m2), atol=1e-6, rtol=1e-6)

    class Opaque:  # a trained policy whose network does not stack
        model = torch.nn.Linear(35, 4)
        accepted_dims = (35,)

        def __call__(self, x: torch.Tensor) -> torch.Tensor:
            return self.model(x)

    with pytest.raises(ValueError, match="cannot be stacked"):
        StackedPolicies(pols[:1] + [Opaque()], "defender", one_architecture=True)
    with pytest.raises(ValueError, match="different architectures"):
        StackedPolicies(pols[:1] + pols[5:6], "defender", one_architecture=True)


def test_sync_free_routing_equals_the_sorted_routing():
    # every member on every row, then a gather (the GPU's fixed-shape path) against the sort-and-pad path
    pols = [_policy(s) for s in range(4)] + [_policy(9, hidden=(12,), activation="tanh"), builtin_expert("combat-defender")]
    sorted_, free = StackedPolicies(pols, "defender"), StackedPolicies(pols, "defender", sync_free=True)
    obs = _states(53)
    member = torch.randint(-1, len(pols), (53,), generator=torch.Generator().manual_seed(1))
    got = free(obs, member)
    torch.testing.assert_close(got, sorted_(obs, member), atol=1e-6, rtol=1e-6)
    assert (got[member < 0] == 0).all()
    free.assign(member)
    torch.testing.assert_close(free(obs), got, atol=0, rtol=0)
    with pytest.raises(ValueError, match="53 members"):
        free(obs[:7])
    disc = [_policy(s, action=gym.spaces.Discrete(3)) for s in range(3)]
    m3 = torch.arange(12) % 3
    assert torch.equal(StackedPolicies(disc, "attacker", sync_free=True)(obs[:12], m3),
                       StackedPolicies(disc, "attacker")(obs[:12], m3))
    env = BatchedCombat(6, config=CombatConfig(observation="egocentric"))  # the state adapter on every row
    env.evaluation = True
    ego = env.reset(seed=3)["defender"]
    two = [_policy(1), _policy(2, obs_dim=21)]
    m2 = torch.tensor([0, 1, 0, 1, 1, 0])
    torch.testing.assert_close(StackedPolicies(two, "defender", env_observation="egocentric", sync_free=True)(ego, m2, env.state()),
                               StackedPolicies(two, "defender", env_observation="egocentric")(ego, m2, env.state()),
                               atol=1e-6, rtol=1e-6)
