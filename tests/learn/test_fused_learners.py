"""Two self-play learners rolled out and updated as one batched computation (``multiagent.fuse_learners``):
the same semantics as separate updates, per learner (optimiser, clip, KL hooks, callbacks), to float rounding."""

import pytest
import torch

from reciperl.learn.callbacks import Callback
from reciperl.learn.learner import update_learners
from reciperl.learn.updater import UpdateJob, update_many
from reciperl.recipe import load_recipe
from reciperl.recipe.overrides import RecipeError
from reciperl.selfplay.runner import SelfPlayRunner, _fuse

TINY = ["rollout.num_envs=8", "rollout.steps_per_env=16", "multiagent.chunk_steps=256", "network.hidden=32,16",
        "update.epochs=3", "update.minibatches=4", "multiagent.eval_episodes=0"]


def _run(name="ippo-engage", *extra, fuse="never", callbacks=(), steps=640):
    r = load_recipe(name, TINY + [f"train.total_steps={steps}", f"multiagent.fuse_learners={fuse}", *extra])
    return SelfPlayRunner(r, seed=0, callbacks=list(callbacks))


def _params(run):
    return {s: torch.cat([p.detach().reshape(-1) for p in run.learners[s].model.parameters()]) for s in run.sides}


def _gap(a, b):
    return max(float((a[s] - b[s]).abs().max()) for s in a)


class Record(Callback):
    wants_gradients = True

    def __init__(self):
        self.events = {}

    def on_optimizer_step(self, e):
        self.events.setdefault(e.agent, []).append(
            (e.which, e.epoch, e.index, e.minibatch.obs.sum().item(), e.gradients["policy"].clone(), float(e.stats["approx_kl"])))


@pytest.mark.parametrize("name, extra", [
    ("ippo-engage", ()),
    ("mappo", ("code_level.adv_norm=minibatch", "code_level.grad_clip=0.5")),
    # the attacker's KL hook stops its loop after one step; the defender goes on alone
    ("ippo", ("trust_region.kind=early_stop", "trust_region.scope=minibatch", "trust_region.kl_estimator=k3",
              "multiagent.side_overrides=[attacker:trust_region.target_kl=1e-9]")),
    ("ippo", ("lr.schedule=kl_adaptive", "lr.kl_variant=rsl_rl")),
])
def test_one_fused_update_equals_the_separate_updates(name, extra):
    runs, records = [], []
    for _ in range(2):
        rec = Record()
        run = _run(name, *extra, callbacks=[rec])
        run.opponents.begin_rollout()
        run.collect(tuple(run.sides))
        runs.append(run)
        records.append(rec)
    a, b = runs
    sep = update_learners([a.learners[s] for s in a.sides], a.callbacks, fused=False)
    fus = update_learners([b.learners[s] for s in b.sides], b.callbacks, fused=True)
    assert _gap(_params(a), _params(b)) < 1e-6
    for s_a, s_b in zip(sep, fus):
        assert s_a.keys() == s_b.keys()
        for k in ("trust_region/optimizer_steps", "trust_region/epochs_done", "trust_region/early_stopped"):
            assert s_a[k] == s_b[k]
        assert s_a["losses/policy"] == pytest.approx(s_b["losses/policy"], abs=1e-5)
    for s in a.sides:  # every optimiser step fired per agent, with its own minibatch and pre-clip gradient
        ea, eb = records[0].events[s], records[1].events[s]
        assert [e[:4] for e in ea] == [e[:4] for e in eb] and len(ea) > 0
        assert all(torch.allclose(x[4], y[4], atol=1e-5) for x, y in zip(ea, eb))
    if "side_overrides" in " ".join(extra):
        assert sep[0]["trust_region/optimizer_steps"] == 1 < sep[1]["trust_region/optimizer_steps"]


@pytest.mark.parametrize("name", ["ippo", "ippo-engage", "mappo"])
def test_twenty_fused_iterations_stay_within_1e_4_of_separate_ones(name):
    # 4 envs x 8 steps, 2 epochs: rounding differences (~1e-7 a step) compound through the rollouts and Adam
    # (about x2 per iteration with 8 x 16 steps and 3 x 4 minibatches, past 1e-4 after 13 iterations)
    small = ["rollout.num_envs=4", "rollout.steps_per_env=8", "update.epochs=2", "update.minibatches=1", "network.hidden=16,16"]
    a, b = _run(name, *small, steps=640), _run(name, *small, fuse="always", steps=640)
    assert not a.fuse_learners and b.fuse_learners
    a.learn()
    b.learn()
    assert a.iteration == b.iteration == 20 and _gap(_params(a), _params(b)) < 1e-4


def test_fused_rollout_samples_each_learners_own_noise():
    a, b = _run(), _run(fuse="always")
    for run in (a, b):
        run.opponents.begin_rollout()
        run.collect(tuple(run.sides))
    for s in a.sides:
        la, lb = a.learners[s], b.learners[s]
        assert torch.equal(la.generator.get_state(), lb.generator.get_state())
        assert torch.allclose(la.storage.actions, lb.storage.actions, atol=1e-5)
        assert torch.allclose(la.model.obs_norm.mean, lb.model.obs_norm.mean, atol=1e-5)


def test_the_information_plane_recorder_on_one_side_of_a_fused_run():
    from reciperl.analysis.recorder import InformationPlaneRecorder

    rows = []
    for fuse in ("never", "always"):
        rec = InformationPlaneRecorder(reference=None, agent="defender", null=0, probe=None)
        run = _run(fuse=fuse, callbacks=[rec], steps=256)
        run.learn()
        rows.append(rec.rows)
    sep, fus = rows
    assert len(sep) == len(fus) == 2 * 3  # 2 updates x 3 epochs: every epoch closed for the recorded side
    for x, y in zip(sep, fus):
        assert x.keys() == y.keys()
        for k in x:
            if k.startswith(("grad", "weight", "mi_", "probe_mi_")) and isinstance(x[k], float):
                assert x[k] == pytest.approx(y[k], rel=1e-3, abs=1e-4, nan_ok=True), k


def test_auto_fuses_on_cuda_only_and_always_refuses_what_cannot_fuse():
    run = _run(fuse="auto")
    learners = list(run.learners.values())
    assert not run.fuse_learners
    assert _fuse("auto", learners, torch.device("cpu")) is False
    assert _fuse("auto", learners, torch.device("cuda")) is True
    with pytest.raises(RecipeError, match="different numbers of envs"):
        _run("ippo", "multiagent.pool_envs_fraction=0.25", fuse="always")
    with pytest.raises(RecipeError, match="shared trunk"):
        _run("ippo", "network.shared=true", fuse="always")
    assert not _run("ippo", "multiagent.pool_envs_fraction=0.25", fuse="auto").fuse_learners


def test_update_many_refuses_jobs_that_cannot_fuse():
    run = _run("ippo")
    run.opponents.begin_rollout()
    run.collect(tuple(run.sides))
    jobs = [run.learners[s].update_job() for s in run.sides]
    short = UpdateJob(jobs[1].model, jobs[1].batch.slice(0, 64), jobs[1].r, jobs[1].st)
    with pytest.raises(ValueError, match="differ in size.*fuse_learners=never"):
        update_many([jobs[0], short], fused=True)
