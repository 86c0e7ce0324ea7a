"""Callbacks: every moment fires, observing changes nothing, raising stops with the last completed iteration."""

import pytest
import torch

import reciperl
from reciperl.io.checkpoint import load_checkpoint
from reciperl.io.rundir import checkpoint_path, create_run_dir
from reciperl.learn.callbacks import Callback, CallbackList
from reciperl.learn.runner import Trainer
from reciperl.recipe import load_recipe

SMALL = ["rollout.num_envs=4", "rollout.steps_per_env=32", "update.epochs=3", "update.minibatches=4"]
ENV = "reciperl/CartPole-v1"


def _recipe(extra=(), steps=640, name="ppo"):
    return load_recipe(name, SMALL + list(extra) + [f"train.total_steps={steps}"])


class Counter(Callback):
    def __init__(self):
        self.n = {}

    def _hit(self, k):
        self.n[k] = self.n.get(k, 0) + 1

    def on_training_start(self, runner): self._hit("training_start")  # noqa: E704
    def on_rollout_start(self, runner): self._hit("rollout_start")  # noqa: E704
    def on_step(self, runner, step): self._hit("step")  # noqa: E704
    def on_rollout_end(self, runner, rollout): self._hit("rollout_end")  # noqa: E704
    def on_iteration_end(self, runner, stats): self._hit("iteration_end")  # noqa: E704
    def on_evaluation(self, runner, result): self._hit("evaluation")  # noqa: E704
    def on_checkpoint(self, runner, path): self._hit("checkpoint")  # noqa: E704
    def on_training_end(self, runner): self._hit("training_end")  # noqa: E704

    def on_optimizer_step(self, event):
        self._hit(f"optimizer_step/{event.which}")


def _weights(t):
    return torch.cat([v.flatten().double() for v in t.model.state_dict().values()])


@pytest.mark.parametrize("name, extra", [("ppo", ["train.eval_every=2"]), ("trpo", []), ("esc", [])])
def test_a_counting_callback_sees_every_moment_and_changes_nothing(tmp_path, name, extra):
    r = _recipe(extra, name=name)
    plain = Trainer(r, ENV, seed=2)
    plain.learn()
    c = Counter()
    counted = Trainer(r, ENV, seed=2, run_dir=create_run_dir("c", tmp_path), callbacks=[c])
    counted.learn()
    assert torch.equal(_weights(plain), _weights(counted)) and torch.equal(plain.obs, counted.obs)
    iters = 5  # 640 / (4 x 32)
    assert c.n["training_start"] == c.n["training_end"] == 1
    assert c.n["rollout_start"] == c.n["rollout_end"] == c.n["iteration_end"] == iters
    assert c.n["step"] == iters * 32
    assert c.n["checkpoint"] == 1  # the final one
    if name == "ppo":
        assert c.n["optimizer_step/policy"] == iters * 3 * 4  # epochs x minibatches per iteration
        assert c.n["evaluation"] == 2  # iterations 2 and 4 (the last is evaluated by the caller)
    elif name == "trpo":
        assert c.n["optimizer_step/natural"] == iters
        assert c.n["optimizer_step/value"] == iters * r.value.epochs * r.value.minibatches
    else:  # esc: early-stopped policy steps, then the separate value optimiser
        assert 1 <= c.n["optimizer_step/policy"] <= iters * r.update.epochs * r.update.minibatches
        assert c.n["optimizer_step/value"] == iters * r.value.epochs * r.value.minibatches


def test_train_api_passes_callbacks():
    c = Counter()
    reciperl.train("ppo", env=ENV, steps=256, runs_dir=None, eval_episodes=1, overrides=SMALL, callbacks=[c])
    assert c.n["iteration_end"] == 2


def test_not_a_callback_is_refused():
    with pytest.raises(TypeError, match="not a reciperl.learn.callbacks.Callback"):
        CallbackList([object()])


class Boom(Exception):
    pass


@pytest.mark.parametrize("moment", ["on_step", "on_optimizer_step", "on_iteration_end"])
def test_a_raising_callback_leaves_the_last_completed_iteration(tmp_path, moment):
    r = _recipe()

    class Raiser(Callback):
        def __init__(self):
            self.iters = 0

        def on_iteration_end(self, runner, stats):
            self.iters += 1
            if moment == "on_iteration_end" and self.iters == 3:
                raise Boom

        def on_step(self, runner, step):
            if moment == "on_step" and self.iters == 3 and step.t == 7:
                raise Boom

        def on_optimizer_step(self, event):
            if moment == "on_optimizer_step" and self.iters == 3 and event.index == 5:
                raise Boom

    run = create_run_dir("boom", tmp_path)
    t = Trainer(r, ENV, seed=0, run_dir=run, callbacks=[Raiser()])
    with pytest.raises(Boom):
        t.learn()
    sd = load_checkpoint(checkpoint_path(run))
    # iteration 3 completed before on_iteration_end ran; a raise inside iteration 4 keeps iteration 3
    assert sd["runner"]["counters"]["iteration"] == 3
    resumed = Trainer.from_checkpoint(checkpoint_path(run), run_dir=run)
    resumed.learn()
    full = Trainer(r, ENV, seed=0)
    full.learn()
    assert torch.equal(_weights(full), _weights(resumed)) and resumed.global_step == full.global_step


class Grads(Callback):
    wants_gradients = True

    def __init__(self):
        self.events = []

    def on_optimizer_step(self, event):
        self.events.append(event)


def test_optimizer_step_event_carries_minibatch_stats_and_preclip_gradients():
    g = Grads()
    t = Trainer(_recipe(["code_level.grad_clip=1e-3", "code_level.grad_clip_scope=global"], steps=128), ENV, seed=0, callbacks=[g])
    t.learn()
    assert len(g.events) == 12
    e = g.events[0]
    assert e.which == "policy" and e.model is t.model and e.learner is t.learner and len(e.minibatch) == 32
    assert set(e.stats) >= {"policy", "value", "entropy", "approx_kl", "clipfrac", "grad_norm"}
    assert all(isinstance(v, torch.Tensor) for v in e.stats.values())
    # the gradients as they were before the (tiny) clip: their norm is the logged pre-clip norm
    pre = torch.sqrt(e.gradients["policy"].square().sum() + e.gradients["value"].square().sum())
    assert torch.allclose(pre, e.stats["grad_norm"].to(pre.dtype), rtol=1e-5) and pre > 1e-3
    # the first minibatch is on-policy: ratios are exactly 1
    assert float(e.stats["approx_kl"]) == 0.0


def test_activations_run_module_hooks_and_match_the_fast_path():
    t = Trainer(load_recipe("infoplane-ppo", ["train.total_steps=64"]), "CartPole-v1", seed=0)
    calls = []
    hooks = [m.register_forward_hook(lambda *a: calls.append(1)) for m in t.model.actor_trunk]
    obs = torch.randn(16, 4)
    acts = t.model.actor_activations(obs)
    assert len(acts) == len(t.recipe.network.hidden) and [a.shape[1] for a in acts] == list(t.recipe.network.hidden)
    assert len(calls) == len(t.model.actor_trunk)
    head = t.model.actor_head
    assert torch.allclose(torch.nn.functional.linear(acts[-1], head.weight, head.bias), t.model.dist_params(obs))
    crit = t.model.critic_activations(obs)
    assert len(crit) == len(t.recipe.network.hidden)
    assert torch.allclose(t.model.critic_head(crit[-1]).squeeze(-1), t.model.value(obs))
    for h in hooks:
        h.remove()


class Layout(Callback):
    """The layout each optimiser-step event states, and the steps of each (which, epoch)."""

    def __init__(self):
        self.layouts, self.steps = set(), {}

    def on_optimizer_step(self, event):
        self.layouts.add((event.which, event.steps_per_epoch, event.epochs))
        key = (event.which, event.epoch)
        self.steps[key] = self.steps.get(key, 0) + 1


@pytest.mark.parametrize("name, extra, want", [
    ("ppo", [], {("policy", 4, 3)}),  # 128 samples in 4 minibatches, 3 epochs
    ("ppo", ["update.minibatches=0", "update.minibatch_size=48"], {("policy", 3, 3)}),  # 48, 48, 32
    ("trpo", [], {("natural", 1, 1)}),  # plus the separate value optimiser's own layout
])
def test_optimizer_steps_carry_the_updates_layout(name, extra, want):
    r = _recipe(extra, steps=256, name=name)
    c = Layout()
    Trainer(r, ENV, seed=0, callbacks=[c]).learn()
    if name == "trpo":
        want = want | {("value", r.value.minibatches, r.value.epochs)}
    assert c.layouts == want
    announced = {which: spe for which, spe, _ in want}
    for (which, _), n in c.steps.items():  # every epoch held the steps it announced, in each of the 2 iterations
        assert n == 2 * announced[which], (which, n)


def test_a_checkpoint_is_written_after_checkpoint_minutes_of_wall_time(tmp_path, monkeypatch):
    """train.checkpoint_every=0 and a tiny train.checkpoint_minutes: the wall clock alone triggers checkpoints."""
    import reciperl.learn.monitors as mon
    from reciperl.learn.callbacks import Callback
    from reciperl.learn.runner import Trainer
    from reciperl.recipe import load_recipe

    clock = [1000.0]
    monkeypatch.setattr(mon.time, "monotonic", lambda: clock[0])

    class Tick(Callback):  # each iteration "takes" 40 s of wall time
        def __init__(self):
            self.saved = []

        def on_iteration_end(self, runner, stats):
            clock[0] += 40.0

        def on_checkpoint(self, runner, path):
            self.saved.append(runner.iteration)

    def run(minutes):
        r = load_recipe("ppo", {"train.total_steps": 6 * 128, "rollout.num_envs": 2, "rollout.steps_per_env": 64,
                                "train.checkpoint_every": 0, "train.checkpoint_minutes": minutes})
        tick = Tick()
        t = Trainer(r, "CartPole-v1", run_dir=tmp_path / f"m{minutes}", callbacks=[tick])
        t.learn()
        t.close_logger()
        return tick.saved

    # the clock moves after the runner's own callbacks: 80 s have passed at iterations 3 and 5, then the end
    assert run(1.0) == [3, 5, 6]
    assert run(0.0) == [6]  # off: only the final checkpoint
