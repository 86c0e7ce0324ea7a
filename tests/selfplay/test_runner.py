"""Self-play: one learner per side (IPPO, MAPPO, S-IPPO presets), chunk populations, the pool draw,
per-env mixing in one batched forward, and bit-exact resume after an interruption."""

import math

import pytest
import torch

from reciperl.envs.gym_adapter import EnvError
from reciperl.learn.callbacks import Callback
from reciperl.recipe.registry import load_recipe
from reciperl.selfplay.population import Population
from reciperl.selfplay.runner import SelfPlayRunner, draw_member, draw_pool_side
from reciperl.selfplay.stacked import StackedPolicies

# tiny: 4 envs x 8 steps = 32 env steps per iteration, chunks of 2 iterations
TINY = ["rollout.num_envs=4", "rollout.steps_per_env=8", "multiagent.chunk_steps=64", "network.hidden=16,16",
        "update.epochs=2", "multiagent.eval_episodes=0", "train.total_steps=192"]


def tiny(name="ippo", *extra):
    return load_recipe(name, TINY + list(extra))


@pytest.mark.parametrize("name, obs_dim, actor_dims, critic_dims", [
    ("ippo", 35, None, None),
    ("mappo", 21 + 35, list(range(21)), list(range(21, 56))),
    ("s-ippo", 35, None, None),
])
def test_presets_build_one_independent_learner_per_side(name, obs_dim, actor_dims, critic_dims):
    run = SelfPlayRunner(tiny(name), seed=0)
    assert run.sides == ("attacker", "defender")
    la, ld = run.learners["attacker"], run.learners["defender"]
    for lr in (la, ld):
        assert lr.obs_shape == (obs_dim,) and lr.num_envs == 4
        m = lr.model
        assert (None if m.actor_index is None else m.actor_index.tolist()) == actor_dims
        assert (None if m.critic_index is None else m.critic_index.tolist()) == critic_dims
        assert m.critic_trunk is not None  # separate actor and critic
    # no parameter sharing, and distinct initial weights
    pa, pd = set(map(id, la.model.parameters())), set(map(id, ld.model.parameters()))
    assert not pa & pd
    assert not torch.equal(la.model.actor_head.weight, ld.model.actor_head.weight)
    run.learn(stop_after_iterations=1)
    assert run.global_step == 32 and run.side_steps == {"attacker": 32, "defender": 32}
    assert all(lr.storage.obs.shape == (8, 4, obs_dim) for lr in (la, ld))


def test_ippo_preset_is_the_thesis_and_isaaclab_settings():
    r = load_recipe("ippo")
    assert (r.objective.clip_eps, r.value.loss, r.value.coef, r.code_level.entropy_coef) == (0.2, "clipped", 1.0, 0.001)
    assert r.network.hidden == (256, 128) and r.network.activation == "elu" and r.network.init == "orthogonal"
    assert math.isclose(r.network.hidden_gain, math.sqrt(2)) and not r.network.shared
    assert (r.lr.schedule, r.lr.kl_variant, r.lr.kl_target) == ("kl_adaptive", "skrl", 0.008)
    assert r.code_level.adv_norm == "batch" and r.code_level.value_norm and r.code_level.obs_norm
    assert (r.rollout.steps_per_env, r.update.epochs, r.update.minibatches, r.lr.lr) == (16, 8, 1, 3e-4)
    assert dict(r.env) == {"observation": "state"} and r.multiagent.pool_prob == 0
    assert dict(load_recipe("mappo").env) == {"observation": "egocentric"}
    assert load_recipe("s-ippo").multiagent.pool_prob == 0.2 and load_recipe("s-ippo").multiagent.pool_sides == "defender"


def test_pool_draw_rate_is_p_and_members_are_uniform():
    g = torch.Generator().manual_seed(0)
    n, p = 2000, 0.2
    sides = ("attacker", "defender")
    draws = [draw_pool_side(g, p, "defender", sides) for _ in range(n)]
    assert set(draws) <= {None, "defender"}
    tol = 4 * math.sqrt(p * (1 - p) / n)  # 4 standard errors
    assert abs(draws.count("defender") / n - p) < tol
    both = [draw_pool_side(g, p, "both", sides) for _ in range(n)]
    assert abs(both.count("defender") / n - p) < tol and abs(both.count("attacker") / n - p) < tol
    assert all(draw_pool_side(g, 0.0, "defender", sides) is None for _ in range(100))
    counts = torch.bincount(torch.tensor([draw_member(g, 5) for _ in range(n)]), minlength=5).double()
    assert ((counts - n / 5).abs() < 4 * math.sqrt(n * 0.2 * 0.8)).all()


def test_s_ippo_chunks_record_the_frozen_opponent_and_pause_the_live_one(tmp_path):
    run = SelfPlayRunner(tiny("s-ippo", "multiagent.pool_prob=1.0"), seed=0, run_dir=tmp_path / "run")
    run.learn(stop_after_iterations=2)  # chunk 0: live against live
    assert run.pooled_side == "defender" and run.pooled_member == "attacker@64"
    before = {k: v.clone() for k, v in run.learners["attacker"].model.state_dict().items()}
    run.learn(stop_after_iterations=2)  # chunk 1: the defender against the frozen attacker@64
    after = run.learners["attacker"].model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # paused: neither acted (normaliser) nor learned
    assert run.side_steps == {"attacker": 64, "defender": 128}
    c0, c1 = run.chunks
    assert c0["pooled_side"] is None and c0["members"] == {"attacker": "attacker@64", "defender": "defender@64"}
    assert (c1["pooled_side"], c1["opponent"], c1["paused"]) == ("defender", "attacker@64", "attacker")
    import json

    assert json.loads((tmp_path / "run" / "chunks.json").read_text())[1]["opponent"] == "attacker@64"


def test_populations_get_one_loadable_member_per_chunk(tmp_path):
    import reciperl

    run = SelfPlayRunner(tiny("mappo"), seed=1, run_dir=tmp_path / "run")
    run.learn()  # 6 iterations: 3 chunks
    for side in run.sides:
        pop = Population.load(tmp_path / "run" / side / "population")
        assert pop.side == side and pop.env_id == "reciperl/Combat-v0"
        assert pop.names == [f"{side}@64", f"{side}@128", f"{side}@192"] and [m.step for m in pop.members] == [64, 128, 192]
        pop.check(side, "reciperl/Combat-v0")
        policy = pop.policy(pop.members[-1])
        obs = run.obs[side]
        want = run.learners[side].model.act_deterministic(obs)
        assert torch.equal(policy(obs), want)  # the last member is the final policy
        assert policy(obs[:, :21]).shape == (4, 4)  # MAPPO's actor also acts on the plain egocentric observation
        side_run = reciperl.load(tmp_path / "run" / side)  # the sub-run's latest policy
        assert torch.equal(side_run(obs), want)
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    head = rows[0].split(",")
    assert len(rows) == 7 and "defender/losses/policy" in head and "attacker/charts/learning_rate" in head
    assert "chunk/index" in head
    side_head = (tmp_path / "run" / "defender" / "metrics.csv").read_text().splitlines()[0].split(",")
    assert "losses/policy" in side_head and "charts/learning_rate" in side_head


def test_a_runner_without_a_run_dir_keeps_its_populations_in_memory(tmp_path, monkeypatch):
    from reciperl.selfplay.population import PopulationError

    monkeypatch.chdir(tmp_path)
    run = SelfPlayRunner(tiny("ippo"), seed=0)
    run.learn()
    pop = run.populations["defender"]
    assert pop.directory is None and len(pop) == 0 and "memory" in repr(pop)
    with pytest.raises(PopulationError, match="in memory only.*run_dir"):
        pop.add_checkpoint(run.policy_state("defender"), run.global_step)
    pop.add_builtin("combat-defender")  # a scripted member needs no directory
    assert pop.names == ["combat-defender"] and list(tmp_path.iterdir()) == []  # nothing written to the working directory


@pytest.mark.parametrize("name", ["ippo", "mappo"])
def test_mixing_stack_equals_each_members_own_forward(name):
    torch.manual_seed(0)
    run = SelfPlayRunner(tiny(name, "code_level.obs_norm_clip=3.0"), seed=0)  # the sides' spaces and layouts
    from reciperl.learn.learner import build_model
    from reciperl.policies import TrainedPolicy

    lr = run.learners["defender"]
    D = lr.obs_shape[0]
    models = []
    for _ in range(4):
        m = build_model(run.recipe, lr.observation_space, lr.action_space, layout=lr.layout)
        m.obs_norm.update(torch.randn(50, D) * 3 + 1)
        models.append(m.eval())

    def stack(ms):  # as the runner stacks a population (SelfPlayRunner._rebuild_stacked)
        pols = [TrainedPolicy(m, lr.observation_space, lr.action_space, plain_observation_dim=21) for m in ms]
        return StackedPolicies(pols, "defender", obs_dim=D, one_architecture=True, legacy_numerics=True)

    st = stack(models)
    idx = torch.tensor([2, 0, 1, 2, 0, 2, 2, 1, 0])  # member 3 plays no row
    st.assign(idx)
    obs = torch.randn(len(idx), D) * 2
    want = torch.stack([models[int(i)].act_deterministic(obs[j:j + 1])[0] for j, i in enumerate(idx)])
    torch.testing.assert_close(st(obs), want, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(st(obs, idx), want, rtol=1e-5, atol=1e-5)  # the same without a fixed assignment
    st.assign(torch.tensor([3, 3]))
    torch.testing.assert_close(st(obs[:2]), models[3].act_deterministic(obs[:2]), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="assign"):
        st(obs)  # 9 rows, 2 assigned
    with pytest.raises(ValueError, match=r"in \[-1, 4\)"):
        st.assign(torch.tensor([0, 4]))
    other = build_model(load_recipe(name, TINY + ["network.hidden=8"]), lr.observation_space, lr.action_space, layout=lr.layout)
    with pytest.raises(ValueError, match="different architectures.*one recipe"):
        stack([models[0], other])


def test_per_env_mixing_plays_frozen_members_in_a_fixed_block(tmp_path):
    r = tiny("ippo", "multiagent.pool_envs_fraction=0.5", "multiagent.pool_sides=defender")
    run = SelfPlayRunner(r, seed=0, run_dir=tmp_path / "run")
    assert run.num_live == {"attacker": 2, "defender": 4}
    assert (run.live_rows["attacker"], run.frozen_rows["attacker"]) == (slice(2, 4), slice(0, 2))
    run.learn()
    assert run.side_steps == {"attacker": 96, "defender": 192}
    assert run.chunks[0].get("mixed_opponents") == {}  # chunk 0: no member yet (the live attacker acts there)
    mixed = run.chunks[2]["mixed_opponents"]  # {frozen side: {member: envs x rollouts}}
    assert set(mixed) == {"attacker"} and set(mixed["attacker"]) <= {"attacker@64", "attacker@128"}
    assert sum(mixed["attacker"].values()) == 4  # 2 envs x 2 rollouts


class StopAt(Callback):
    def __init__(self, iteration):
        self.iteration = iteration

    def on_iteration_end(self, runner, stats):
        if runner.iteration == self.iteration:
            raise KeyboardInterrupt


def _state(run):
    return {s: {**{f"m.{k}": v for k, v in lr.model.state_dict().items()},
                **{f"o.{k}": v for k, v in _flat(lr.state.optimizer.state_dict()["state"]).items()}}
            for s, lr in run.learners.items()}


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        elif isinstance(v, torch.Tensor):
            out[f"{prefix}{k}"] = v
    return out


def _same(a, b):
    return a.keys() == b.keys() and all(x.keys() == b[s].keys() and all(torch.equal(x[k], b[s][k]) for k in x)
                                        for s, x in a.items())


@pytest.mark.parametrize("extra", [
    ("multiagent.pool_prob=0.5", "multiagent.pool_sides=both"),
    ("multiagent.pool_envs_fraction=0.25", "multiagent.pool_sides=both"),
    ("multiagent.pool_envs_fraction=0.25", "multiagent.pool_weighting=pfsp"),
    ("multiagent.pool_envs_fraction=0.25", "multiagent.pool_anchors=attacker=builtin:combat-attacker",
     "multiagent.pool_anchor_prob=0.5"),
])
def test_resume_after_an_interruption_is_bit_exact(tmp_path, extra):
    r = tiny("s-ippo" if "pool_prob" in extra[0] else "ippo", "train.total_steps=256", *extra)
    ref = SelfPlayRunner(r, seed=3, run_dir=tmp_path / "ref")
    ref.learn()
    run = SelfPlayRunner(r, seed=3, run_dir=tmp_path / "cut", callbacks=[StopAt(5)])
    with pytest.raises(KeyboardInterrupt) as e:
        run.learn()
    assert e.value.run_dir == tmp_path / "cut"
    again = SelfPlayRunner.from_checkpoint(tmp_path / "cut")
    assert again.iteration == 5 and again.chunk == 2 and again.chunk_iteration == 1
    again.learn()
    assert _same(_state(ref), _state(again))
    assert torch.equal(ref.pool_generator.get_state(), again.pool_generator.get_state())
    assert all(torch.equal(ref.obs[s], again.obs[s]) for s in ref.sides)
    assert any(c["pooled_side"] or c.get("mixed_opponents") for c in ref.chunks)
    assert [c["members"] for c in ref.chunks] == [c["members"] for c in again.chunks]
    assert [c.get("opponent") for c in ref.chunks] == [c.get("opponent") for c in again.chunks]
    assert [c.get("mixed_opponents") for c in ref.chunks] == [c.get("mixed_opponents") for c in again.chunks]
    assert [c.get("mixed_scores") for c in ref.chunks] == [c.get("mixed_scores") for c in again.chunks]
    if "pool_envs_fraction" in extra[0]:  # games against frozen members ended and were scored
        assert any(c.get("mixed_scores") for c in ref.chunks)
        assert ref.opponents.mixed_scores == again.opponents.mixed_scores
    for s in ref.sides:
        assert Population.load(tmp_path / "cut" / s / "population").names == ref.populations[s].names
    ref_rows = (tmp_path / "ref" / "metrics.csv").read_text().splitlines()
    cut_rows = (tmp_path / "cut" / "metrics.csv").read_text().splitlines()
    assert len(cut_rows) == len(ref_rows) == 9


def test_a_kill_during_a_chunk_end_drops_the_members_written_after_the_checkpoint(tmp_path, monkeypatch):
    r = tiny("s-ippo", "multiagent.pool_prob=0.5", "multiagent.eval_episodes=1", "train.total_steps=256")
    dummy = {"mean_return": 0.0, "std_return": 0.0, "episodes": 1.0}
    monkeypatch.setattr(SelfPlayRunner, "yardstick", lambda self, side, episodes=None: dict(dummy))
    ref = SelfPlayRunner(r, seed=5, run_dir=tmp_path / "ref")
    ref.learn()

    def dying(self, side, episodes=None):
        if self.chunk == 2:  # the chunk end of iteration 6: both sides' members are already written
            raise KeyboardInterrupt
        return dict(dummy)

    monkeypatch.setattr(SelfPlayRunner, "yardstick", dying)
    run = SelfPlayRunner(r, seed=5, run_dir=tmp_path / "cut")
    with pytest.raises(KeyboardInterrupt):
        run.learn()
    assert len(Population.load(tmp_path / "cut" / "defender" / "population")) == 3  # one more than the checkpoint
    monkeypatch.setattr(SelfPlayRunner, "yardstick", lambda self, side, episodes=None: dict(dummy))
    again = SelfPlayRunner.from_checkpoint(tmp_path / "cut")
    assert again.iteration == 5 and len(again.populations["defender"]) == 2
    again.learn()
    assert _same(_state(ref), _state(again))
    for s in ref.sides:
        assert Population.load(tmp_path / "cut" / s / "population").names == ref.populations[s].names


def test_yardstick_against_the_scripted_opponent_is_reproducible():
    run = SelfPlayRunner(tiny("ippo", "multiagent.eval_episodes=2"), seed=0)
    a = run.yardstick("defender")
    b = run.yardstick("defender")
    assert a == b and a["episodes"] == 2 and {"win_rate", "draw_rate", "loss_rate"} <= set(a)
    assert math.isclose(a["win_rate"] + a["draw_rate"] + a["loss_rate"], 1.0)
    assert a["win_rate"] == a["outcome/defender_win"]


@pytest.mark.parametrize("extra, match", [
    (("multiagent.pool_prob=0.2", "multiagent.pool_envs_fraction=0.25"), "alternatives"),
    (("multiagent.pool_prob=0.6", "multiagent.pool_sides=both"), "pool_prob must be <= 0.5"),
    (("multiagent.pool_envs_fraction=0.1",), "is no env"),
    (("multiagent.pool_envs_fraction=0.9",), "leaves a side no env"),
    (("multiagent.pool_weighting=pfsp",), "pool_envs_fraction > 0"),
    (("multiagent.pool_anchors=attacker=builtin:combat-attacker",), "pool_envs_fraction > 0"),
    (("multiagent.pool_envs_fraction=0.25", "multiagent.pool_anchor_prob=0.5"), "names none"),
])
def test_impossible_pool_settings_are_one_line_errors(extra, match):
    with pytest.raises(ValueError, match=match):
        SelfPlayRunner(tiny("ippo", *extra), seed=0)


def test_a_single_agent_env_id_is_refused():
    with pytest.raises(EnvError, match="not a multi-agent env"):
        SelfPlayRunner(tiny("ippo"), env_id="CartPole-v1")


@pytest.mark.slow
def test_ippo_sides_learn_to_stop_crashing(tmp_path):
    """A short IPPO run (64 envs, 262,144 steps, about 3 minutes): the attacker, which first crashes in every
    episode, mostly stops crashing (the measured 640k-step run drew every training game by then)."""
    from reciperl.io.logging import read_metrics

    r = load_recipe("ippo", ["rollout.num_envs=64", "multiagent.chunk_steps=131072", "train.total_steps=262144",
                             "multiagent.eval_episodes=0"])
    run = SelfPlayRunner(r, seed=0, run_dir=tmp_path / "run")
    run.learn()
    crash = [row["attacker/outcome/attacker_crash"] for row in read_metrics(tmp_path / "run" / "metrics.csv")
             if "attacker/outcome/attacker_crash" in row]
    assert max(crash[: len(crash) // 2]) > 0.9 and crash[-1] < 0.4  # seed 0: 1.0, then 0.23 (last 100 episodes)
