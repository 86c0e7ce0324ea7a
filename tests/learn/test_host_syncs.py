"""Host synchronisations in the step loop, found on the CPU.

On a GPU, Python that branches on a tensor's value (``bool(t)``, ``t.item()``, ``.tolist()``,
``.cpu()``, ``.nonzero()``, indexing with a boolean mask) waits for the device to finish everything
queued before it. Inside the step loop that stalls every step; once per rollout it costs little.
:class:`SyncDetector` (a ``TorchFunctionMode``) records every such call made while one rollout is
collected, with the innermost reciperl function that made it, so the loop can be checked on a CPU
(``torch.cuda.set_sync_debug_mode`` needs a GPU). A call inside ``finish_rollout`` or
``EpisodeStats.flush`` (once per rollout, after the loop) is allowed; any other must be in
:data:`KNOWN`, the syncs the GPU path still has, each with why. A new one fails the test; so does a
listed one that is gone (then remove it from the list).
"""

from __future__ import annotations

import collections
import traceback
from typing import Any

import pytest
import torch
from torch.overrides import TorchFunctionMode

#: what waits for the device: reading a value on the host, or an output whose size depends on values
SYNCING = {"item", "__bool__", "tolist", "nonzero", "__float__", "__int__", "__index__", "cpu", "numpy", "masked_select"}
#: functions that run once per rollout, after its steps
PER_ROLLOUT = {"finish_rollout", "flush"}
#: the step loop's remaining syncs on the CPU, (module, function) -> why: each env's auto-reset branch,
#: which resets only the rows that ended (skipping it when none did saves a reset's work every step).
#: On CUDA the hover, navigation and combat envs reset every step instead (``reset_every_step``, tested
#: below: no sync).
KNOWN = {
    ("reciperl/envs/drones/hover.py", "step"): "if bool(done.any()): the auto-reset of finished rows",
    ("reciperl/envs/drones/nav.py", "step"): "if bool(done.any()), done.nonzero(): the auto-reset of finished rows",
    ("reciperl/envs/drones/combat.py", "step"): "if bool(done.any()): the auto-reset of finished rows",
    ("reciperl/envs/drones/combat.py", "_reset_done"): "done.nonzero(): the rows to reset",
}


def _bool_index(idx: Any) -> bool:
    return any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in (idx if isinstance(idx, tuple) else (idx,)))


class SyncDetector(TorchFunctionMode):
    """Records ``(module, function, op)`` of every syncing call (the innermost reciperl frame) and how often."""

    def __init__(self) -> None:
        super().__init__()
        self.in_loop: collections.Counter = collections.Counter()
        self.per_rollout: collections.Counter = collections.Counter()

    def __torch_function__(self, func, types, args=(), kwargs=None):  # noqa: ANN001, ANN204 - the mode protocol
        name = getattr(func, "__name__", "")
        if name in SYNCING or (name in ("__getitem__", "__setitem__") and len(args) > 1 and _bool_index(args[1])):
            frames = [f for f in traceback.extract_stack() if "/reciperl/" in f.filename and "/tests/" not in f.filename]
            if frames:
                where = frames[-1]
                module = "reciperl/" + where.filename.split("/reciperl/")[-1]
                counter = self.per_rollout if any(f.name in PER_ROLLOUT for f in frames) else self.in_loop
                counter[(module, where.name, name)] += 1
        return func(*args, **(kwargs or {}))


def _collect_syncs(run: Any) -> SyncDetector:
    """The syncs of the second of two rollouts (the first does the lazy set-up); no update in between."""
    collect = (lambda: run.collect(run.opponents.active(tuple(run.learners)))) if run.multi else run.collect
    collect()
    d = SyncDetector()
    with torch.no_grad(), d:
        collect()
    return d


def _hover() -> Any:
    from reciperl.learn.runner import Trainer
    from reciperl.recipe.registry import load_recipe

    return Trainer(load_recipe("isaaclab-quadcopter-ppo", ["rollout.num_envs=64", "rollout.steps_per_env=24"]),
                   "reciperl/QuadcopterHover-v0", seed=0)


def _nav() -> Any:
    from reciperl.learn.runner import Trainer
    from reciperl.recipe.registry import load_recipe

    return Trainer(load_recipe("nav-lidar-ppo", ["rollout.num_envs=16", "rollout.steps_per_env=24", "env.episode_length_s=0.4"]),
                   "reciperl/NavSpikesLidar-v0", seed=0)


def _combat() -> Any:
    from reciperl.recipe.registry import load_recipe
    from reciperl.selfplay.runner import SelfPlayRunner

    return SelfPlayRunner(load_recipe("ippo-engage", ["rollout.num_envs=64", "multiagent.eval_episodes=0"]), seed=0)


def _combat_mixing_gpu_path(root: Any) -> Any:
    """Self-play with per-env mixing (pfsp, anchors) on the GPU's sync-free paths, forced on the CPU."""
    from reciperl.recipe.registry import load_recipe
    from reciperl.selfplay.runner import SelfPlayRunner

    run = SelfPlayRunner(load_recipe("ippo-engage", [
        "rollout.num_envs=64", "multiagent.eval_episodes=0", "multiagent.pool_envs_fraction=0.25",
        "multiagent.pool_sides=both", "multiagent.pool_weighting=pfsp", "multiagent.pool_anchor_prob=0.5",
        "multiagent.pool_anchors=attacker=builtin:combat-attacker,defender=builtin:combat-defender-balanced"]),
        seed=0, run_dir=root)
    run.env.reset_every_step = True
    for step in (256, 512):  # two frozen members per side (a stack of two) beside each side's anchor
        for side in run.learners:
            run.populations[side].add_checkpoint(run.policy_state(side), step)
    run.opponents.use_sync_free()  # rebuilds the stacks sync-free
    run.opponents.begin_rollout()  # (once per rollout: the pfsp weights)
    assert [len(g.members) for g in run.opponents._stacked["attacker"].groups] == [2, 1]
    return run


def _combat_fused_gpu_path(root: Any) -> Any:
    """Self-play with the two learners fused (their stacked rollout forward) and the env on its GPU reset path."""
    from reciperl.recipe.registry import load_recipe
    from reciperl.selfplay.runner import SelfPlayRunner

    run = SelfPlayRunner(load_recipe("ippo-engage", ["rollout.num_envs=64", "multiagent.eval_episodes=0",
                                                     "multiagent.fuse_learners=always"]), seed=0, run_dir=root)
    run.env.reset_every_step = True
    assert run.fuse_learners
    return run


CASES = {"hover": _hover, "nav": _nav, "combat-selfplay": _combat, "combat-mixing-gpu-path": _combat_mixing_gpu_path,
         "combat-fused-gpu-path": _combat_fused_gpu_path}


@pytest.fixture(scope="module")
def syncs(tmp_path_factory) -> dict[str, SyncDetector]:
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("runs")
    return {name: _collect_syncs(make(root / name) if name.endswith("gpu-path") else make()) for name, make in CASES.items()}


@pytest.mark.parametrize("case", list(CASES))
def test_the_step_loop_syncs_only_where_listed(syncs, case) -> None:
    d = syncs[case]
    new = sorted({(m, f) for m, f, _ in d.in_loop} - set(KNOWN))
    assert not new, f"new host syncs in the step loop: {[(k, n) for k, n in d.in_loop.items() if k[:2] in set(new)]}"
    if case.endswith("gpu-path"):  # the GPU's paths have none at all
        assert not d.in_loop, dict(d.in_loop)
    assert sum(d.per_rollout.values()) > 0  # the detector sees the once-per-rollout reads (it is not blind)


def test_every_listed_sync_is_still_there(syncs) -> None:
    seen = {(m, f) for d in syncs.values() for m, f, _ in d.in_loop}
    assert set(KNOWN) <= seen, f"gone from the step loop (remove them from KNOWN): {sorted(set(KNOWN) - seen)}"


def test_the_detector_attributes_a_sync_to_its_function() -> None:
    def branchy(x: torch.Tensor) -> int:
        return int(x.sum()) if bool(x.any()) else 0

    d = SyncDetector()
    with d:
        branchy(torch.ones(3))
    # called from this test file, so no reciperl frame: nothing recorded; a reciperl function is
    from reciperl.learn.monitors import EpisodeStats

    assert not d.in_loop
    stats = EpisodeStats()
    with d:
        stats.record({"done": torch.tensor([True, False]), "episode_return": torch.tensor([1.0, 2.0]),
                      "episode_length": torch.tensor([3, 4])})
    assert ("reciperl/learn/monitors.py", "record", "cpu") in d.in_loop
    assert stats.returns == collections.deque([1.0], maxlen=100)


# ---------------------------------------------------------------- the auto-reset without a sync (the GPU default)
def _envs(kind: str, every_step: bool, device: str = "cpu") -> Any:
    if kind == "hover":
        from reciperl.envs.drones.hover import BatchedHover, HoverConfig

        env = BatchedHover(32, device=device, config=HoverConfig(episode_length_s=0.5))
    elif kind.startswith("nav"):
        from reciperl.envs.drones.nav import BatchedNav, NavConfig

        obs = kind.split("-")[1]
        env = BatchedNav(32, obs=obs, device=device, config=NavConfig(episode_length_s=0.5, camera_width=16, camera_height=12))
    else:
        from reciperl.envs.drones.combat import BatchedCombat, CombatConfig

        env = BatchedCombat(32, device=device, config=CombatConfig(episode_length_s=0.5))
    env.reset_every_step = every_step
    env.reset(seed=3)
    return env


def _act(env: Any, g: torch.Generator) -> Any:
    if hasattr(env, "possible_agents"):
        return {a: torch.rand(env.num_envs, 4, generator=g) * 2 - 1 for a in env.possible_agents}
    return torch.rand(env.num_envs, 4, generator=g) * 2 - 1


def test_the_tournament_loop_syncs_only_where_listed(monkeypatch) -> None:
    # the GPU's game loop (sync_free) on the GPU's env reset (every step), both forced on the CPU
    from reciperl.envs.drones.combat import BatchedCombat
    from reciperl.selfplay.tournament import SYNC_EVERY, play_tournament

    init = BatchedCombat.__init__

    def every_step(self, *a, **k) -> None:
        init(self, *a, **k)
        self.reset_every_step = True

    monkeypatch.setattr(BatchedCombat, "__init__", every_step)
    d = SyncDetector()
    with d:
        res = play_tournament("builtin:combat-attacker", "builtin:combat-defender", matches=24, num_envs=8, sync_free=True)
    loop = {k: n for k, n in d.in_loop.items() if k[1] != "play_tournament"}  # set-up and the final read: once each
    reads = loop.pop(("reciperl/selfplay/tournament.py", "_play_sync_free", "__int__"))
    assert reads <= res.meta["env_steps"] // (8 * SYNC_EVERY) + 2  # one read of the count per SYNC_EVERY steps
    # what is left: StackedPolicies routes every env to its member's group, whose sizes depend on the
    # members playing (a sort and the largest block; scripted members are one group each)
    assert {k[:2] for k in loop} == {("reciperl/selfplay/stacked.py", "_routes")}, loop


@pytest.mark.parametrize("kind", ["hover", "combat", "nav-lidar", "nav-camera"])
def test_reset_every_step_has_no_sync_and_plays_the_same_first_episodes(kind) -> None:
    from reciperl.envs.drones import combat, hover, nav

    module = {"hover": hover, "combat": combat, "nav": nav}[kind.split("-")[0]].__file__.split("/reciperl/")[-1]
    firsts: dict[bool, Any] = {}
    for every in (False, True):
        env, g = _envs(kind, every), torch.Generator().manual_seed(0)
        ended = torch.zeros(env.num_envs, dtype=torch.bool)
        first_return = torch.full((env.num_envs,), float("nan"), dtype=torch.float64)
        d = SyncDetector()
        for _ in range(60):  # episodes of 25 steps (0.5 s at 50 Hz): two resets of every env
            with d:
                _, _, term, trunc, info = env.step(_act(env, g))
            if info:
                done = info["done"]
                ret = info["episode_return"]["attacker"] if isinstance(info["episode_return"], dict) else info["episode_return"]
                new = done & ~ended
                first_return[new] = ret[new]
                ended |= done
            if every:
                assert "final_obs" in info  # the episode-end keys at every step
        syncs = {(m, f) for m, f, _ in d.in_loop if m.endswith(module)}
        assert bool(syncs) != every, syncs  # the gated reset asks whether some episode ended; the other never does
        assert bool(ended.all())
        firsts[every] = first_return
    # until the first reset the two modes are the same episodes: the same return at each env's first end
    torch.testing.assert_close(firsts[True], firsts[False], rtol=0, atol=0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("kind", ["hover", "combat", "nav-lidar"])
def test_env_steps_on_cuda_without_a_host_sync(kind) -> None:
    # the device's own check: any sync in the step (a read, or a pageable host-to-device copy) raises
    env = _envs(kind, every_step=True, device="cuda")
    g = torch.Generator(device="cuda").manual_seed(0)

    def act() -> Any:
        u = lambda: torch.rand(env.num_envs, 4, generator=g, device="cuda") * 2 - 1  # noqa: E731
        return {a: u() for a in env.possible_agents} if hasattr(env, "possible_agents") else u()

    for _ in range(2):  # warm-up: lazily built constants may copy to the device once
        env.step(act())
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(40):  # episodes of 25 steps: every env resets at least once
            env.step(act())
    finally:
        torch.cuda.set_sync_debug_mode("default")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_fused_selfplay_steps_on_cuda_without_a_host_sync() -> None:
    # the step loop of a self-play rollout with both learners fused (multiagent.fuse_learners=auto on CUDA):
    # the stacked actor forward, each side's sampling, the env step and each learner's observe
    from reciperl.recipe.registry import load_recipe
    from reciperl.selfplay.runner import SelfPlayRunner

    run = SelfPlayRunner(load_recipe("ippo-engage", ["rollout.num_envs=64", "rollout.steps_per_env=16",
                                                     "multiagent.eval_episodes=0", "train.device=cuda"]), seed=0)
    assert run.fuse_learners  # auto fuses on CUDA
    active = tuple(run.learners)
    run.opponents.begin_rollout()
    obs = run.obs

    def step(obs: Any) -> Any:
        actions = run._actions(obs, active)
        nobs, rew, term, trunc, info = run.env.step(actions)
        final = info.get("final_obs")
        for s in active:
            sl = run.rows[s]
            run.learners[s].observe(rew[s][sl], term[sl], trunc[sl], None if final is None else final[s][sl])
        return nobs

    with torch.no_grad():
        for _ in range(2):  # warm-up: lazily built constants may copy to the device once
            obs = step(obs)
        torch.cuda.set_sync_debug_mode("error")
        try:
            for _ in range(12):
                obs = step(obs)
        finally:
            torch.cuda.set_sync_debug_mode("default")
