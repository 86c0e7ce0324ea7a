"""The update loop itself, checked step by step through on_optimizer_step events.

Early stopping really ends the loop (and SB3's minibatch check skips the step that would exceed
the target), rsl_rl's KL-adaptive rate is set before the step of the minibatch that measured it,
the entropy bonus changes the gradient by exactly its coefficient, the separate value optimiser
leaves the policy alone (and the policy steps leave the value alone), and ``shuffle=once`` reuses
one permutation across epochs.
"""

import copy

import pytest
import torch

from reciperl.learn.callbacks import Callback
from reciperl.learn.runner import Trainer
from reciperl.optim.schedules import KLAdaptiveLR
from reciperl.recipe import load_recipe

ENV = "reciperl/CartPole-v1"


class Record(Callback):
    wants_gradients = True

    def __init__(self, snapshot=False):
        self.events, self.lrs, self.models, self.snapshot = [], [], [], snapshot

    def on_optimizer_step(self, event):
        self.events.append(event)
        opt = event.learner.state.optimizer
        self.lrs.append(opt.param_groups[0]["lr"] if opt is not None else None)
        if self.snapshot:
            self.models.append(copy.deepcopy(event.model))


def _trainer(name, extra, cb, env=ENV, steps=256):
    r = load_recipe(name, ["rollout.num_envs=4", "rollout.steps_per_env=64", f"train.total_steps={steps}"] + list(extra))
    return Trainer(r, env, seed=0, callbacks=[cb])


def test_minibatch_early_stop_skips_the_step_that_would_exceed_the_target():
    cb = Record()
    t = _trainer("ppo", ["trust_region.kind=early_stop", "trust_region.scope=minibatch", "trust_region.target_kl=1e-9",
                         "trust_region.kl_estimator=k3", "update.epochs=4", "update.minibatches=4"], cb, steps=256)
    stats = t.iterate()
    # minibatch 1 is on-policy (KL exactly 0): stepped; minibatch 2 measures KL > 0 > 1e-9: no step, loop over
    assert len(cb.events) == 1 and stats["trust_region/early_stopped"] == 1.0
    assert stats["trust_region/optimizer_steps"] == 1.0 and stats["trust_region/epochs_done"] == 1.0


def test_step_early_stop_ends_the_iteration_after_the_step_that_exceeded():
    cb = Record()
    t = _trainer("esc", ["trust_region.target_kl=1e-9"], cb)
    stats = t.iterate()
    policy_steps = [e for e in cb.events if e.which == "policy"]
    assert len(policy_steps) == 1 and stats["trust_region/early_stopped"] == 1.0  # of 80 planned
    assert len(cb.events) - 1 == t.recipe.value.epochs * t.recipe.value.minibatches  # the value optimiser still runs


def test_epoch_early_stop_checks_at_the_end_of_each_epoch():
    cb = Record()
    t = _trainer("ppo", ["trust_region.kind=early_stop", "trust_region.scope=epoch", "trust_region.target_kl=1e-9",
                         "trust_region.kl_estimator=k3", "update.epochs=4", "update.minibatches=4"], cb)
    stats = t.iterate()
    assert len(cb.events) == 4 and stats["trust_region/epochs_done"] == 1.0  # CleanRL: the whole first epoch runs


def test_rsl_rl_adaptive_rate_is_set_before_the_step_of_the_minibatch_that_measured_it():
    cb = Record(snapshot=True)
    t = _trainer("rsl-rl-ppo", ["update.epochs=3", "update.minibatches=4", "lr.kl_target=1e-4"], cb)
    before = copy.deepcopy(t.model)
    opt = t.state.optimizer
    lr0 = opt.param_groups[0]["lr"]
    used, step = [], opt.step

    def recording_step(*a, **k):  # the rate the optimiser step actually uses
        used.append(opt.param_groups[0]["lr"])
        return step(*a, **k)

    opt.step = recording_step
    t.iterate()
    rule = KLAdaptiveLR("rsl_rl", 1e-4)
    lr = lr0
    changed = 0
    for k, e in enumerate(cb.events):
        pre = before if k == 0 else cb.models[k - 1]  # the parameters this minibatch's forward pass saw
        with torch.no_grad():
            kl = float(pre.dist.kl(e.minibatch.dist_params, pre.dist_params(e.minibatch.obs)).mean())
        new = rule.step(kl, lr)
        changed += new != lr
        lr = new
        assert used[k] == pytest.approx(lr, rel=1e-12), k  # the rate the step used already reflects its own KL
    assert changed >= 2


def test_entropy_bonus_changes_the_log_std_gradient_by_exactly_its_coefficient():
    grads = {}
    for coef in (0.0, 0.1):
        cb = Record()
        t = _trainer("ppo", [f"code_level.entropy_coef={coef}", "code_level.grad_clip=0", "update.epochs=1", "update.minibatches=1"],
                     cb, env="Pendulum-v1", steps=256)
        t.iterate()
        grads[coef] = cb.events[0].gradients["policy"]
    d = grads[0.1] - grads[0.0]
    # the Gaussian entropy is sum(log_std) + const per sample: d(-c * mean entropy)/d log_std_i = -c
    assert torch.allclose(d[-1:], torch.tensor([-0.1]), atol=1e-6)  # log_std is the last policy parameter
    assert torch.allclose(d[:-1], torch.zeros_like(d[:-1]), atol=1e-7)


def test_separate_value_optimiser_steps_only_the_value_function():
    class Params(Callback):
        def __init__(self):
            self.rows = []

        def on_optimizer_step(self, event):
            st = event.learner.state
            self.rows.append((event.which, st.policy_flat.data.clone(), st.value_flat.data.clone()))

    cb = Params()
    t = _trainer("iwpg", ["update.epochs=3"], cb)
    p0, v0 = t.state.policy_flat.data.clone(), t.state.value_flat.data.clone()
    t.iterate()
    whichs = [w for w, _, _ in cb.rows]
    assert whichs == ["policy"] * 3 + ["value"] * (t.recipe.value.epochs * t.recipe.value.minibatches)
    last_policy = cb.rows[2]
    assert not torch.equal(last_policy[1], p0) and torch.equal(last_policy[2], v0)  # policy steps: value untouched
    for w, p, v in cb.rows[3:]:
        assert torch.equal(p, last_policy[1])  # value steps: policy untouched
    assert not torch.equal(cb.rows[-1][2], v0)


@pytest.mark.parametrize("shuffle, same", [("once", True), ("each_epoch", False)])
def test_shuffle_once_reuses_one_permutation(shuffle, same):
    cb = Record()
    t = _trainer("ppo", [f"update.shuffle={shuffle}", "update.epochs=2", "update.minibatches=4"], cb)
    t.iterate()
    first, second = [e.minibatch.obs for e in cb.events[:4]], [e.minibatch.obs for e in cb.events[4:]]
    assert all(torch.equal(a, b) for a, b in zip(first, second)) is same


@pytest.mark.parametrize("name", ["npg", "trpo"])
def test_natural_steps_maximise_the_objective_registrys_surrogate(name, monkeypatch):
    from reciperl.objectives import policy

    def final_policy():
        t = _trainer(name, [], Record())
        t.iterate()
        return t.state.policy_flat.data.clone()

    plain = final_policy()
    calls = []
    iwpg = policy.SURROGATES["iwpg"]
    monkeypatch.setitem(policy.SURROGATES, "iwpg", lambda x: calls.append(x) or iwpg(x))
    assert torch.equal(final_policy(), plain)  # the same numbers, now read through the registry
    assert len(calls) >= 3  # the gradient, the step's evaluations (NPG: improvement; TRPO: the line search), the logged loss
