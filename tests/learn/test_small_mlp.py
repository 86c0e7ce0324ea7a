"""The NumPy backend of the first-order update (``network.backend=numpy``) against autograd.

The same seeded learner, the same batch: every gradient of the first minibatch (the callbacks'
pre-clip gradients) and the weights after whole updates agree with the autograd path to float32
rounding, on a categorical and a Gaussian head (learned and fixed std), with and without the entropy
bonus, mse and clipped value losses, tanh and relu, observation normalisation and the KL hooks; every
callback moment still fires; what it cannot run is refused in one line, or left to autograd by ``auto``.
"""

from __future__ import annotations

import io

import gymnasium as gym
import numpy as np
import pytest
import torch

from reciperl.learn.callbacks import Callback, CallbackList
from reciperl.learn.learner import Learner
from reciperl.learn.runner import Trainer
from reciperl.learn.storage import Batch
from reciperl.learn.updater import update
from reciperl.recipe import load_recipe



class Grads(Callback):
    wants_gradients = True

    def __init__(self) -> None:
        self.events: list = []

    def on_optimizer_step(self, event) -> None:
        self.events.append(event)


DISCRETE = gym.spaces.Discrete(3)
BOX = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
OBS = gym.spaces.Box(-np.inf, np.inf, (5,), np.float32)


def _learner(action_space, extra, backend: str) -> Learner:
    r = load_recipe("infoplane-ppo", [f"network.backend={backend}", "update.epochs=3", "update.minibatch_size=16"] + list(extra))
    torch.manual_seed(0)
    return Learner(r, OBS, action_space, num_envs=1, seed=0)


def _batch(lr: Learner, n: int = 64, seed: int = 1) -> Batch:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 5, generator=g) * 2.0
    with torch.no_grad():
        params = lr.model.dist_params(obs)
        params = params + 0.3 * torch.randn(params.shape, generator=g)  # the data's policy: not the current one
        if lr.dist.discrete:
            actions = torch.randint(0, 3, (n,), generator=g)
        else:
            actions = torch.randn(n, 2, generator=g).clamp(-2, 2)
        logp = lr.dist.log_prob(params, actions)
        values = lr.model.value_raw(obs) + 0.5 * torch.randn(n, generator=g)
    return Batch(obs, actions, logp, params, values, torch.randn(n, generator=g), torch.randn(n, generator=g) * 3.0)


CASES = {
    "categorical": (DISCRETE, []),
    "categorical, entropy bonus, clipped value, relu, value half": (
        DISCRETE, ["code_level.entropy_coef=0.05", "value.loss=clipped", "network.activation=relu", "value.half=true"]),
    "categorical, observation normaliser, batch advantages, SB3 early stop": (
        DISCRETE, ["code_level.obs_norm=true", "code_level.adv_norm=batch", "trust_region.kind=early_stop",
                   "trust_region.scope=minibatch", "trust_region.target_kl=0.03"]),
    "gaussian, learned std, entropy bonus": (BOX, ["code_level.entropy_coef=0.01", "noise.std_init=0.6"]),
    "gaussian, fixed std, KL-adaptive lr": (BOX, ["noise.std_mode=fixed", "lr.schedule=kl_adaptive", "code_level.grad_clip=0"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_numpy_gradients_and_updates_equal_autograd(case: str):
    space, extra = CASES[case]
    ref, fast = _learner(space, extra, "autograd"), _learner(space, extra, "numpy")
    assert ref.state.numpy_step is None and fast.state.numpy_step is not None
    for a, b in zip(ref.model.parameters(), fast.model.parameters()):
        assert torch.equal(a, b)
    if ref.model.obs_norm is not None:  # moments that are not the identity
        data = torch.randn(100, 5, generator=torch.Generator().manual_seed(7)) * 3 + 1
        for lr in (ref, fast):
            lr.model.update_normalizer(data)
    steps, compared = 0, False
    for it in range(3):
        batch = _batch(ref, seed=it + 1)
        cb = {k: Grads() for k in ("ref", "fast")}
        s_ref = update(ref.model, batch, ref.recipe, ref.state, CallbackList([cb["ref"]]), ref)
        s_fast = update(fast.model, batch, fast.recipe, fast.state, CallbackList([cb["fast"]]), fast)
        er, ef = cb["ref"].events, cb["fast"].events
        assert len(er) == len(ef)  # every optimiser step fired (an early stop stops both at the same step)
        steps += len(er)
        if er and not compared:  # the first minibatch's pre-clip gradients, per buffer
            compared = True
            for k in er[0].gradients:
                torch.testing.assert_close(ef[0].gradients[k], er[0].gradients[k], rtol=1e-5, atol=1e-6)
        for e1, e2 in zip(er, ef):
            assert (e1.epoch, e1.index, e1.which) == (e2.epoch, e2.index, e2.which)
            for k in e1.stats:
                torch.testing.assert_close(e2.stats[k].float(), e1.stats[k].float(), rtol=1e-4, atol=1e-5)
        assert s_fast.keys() == s_ref.keys()
        for k in ("losses/policy", "losses/value", "losses/entropy", "losses/approx_kl", "losses/clipfrac", "losses/kl"):
            if k in s_ref:
                    assert s_fast[k] == pytest.approx(s_ref[k], rel=1e-4, abs=1e-6), k
    assert steps > 0 and compared
    for a, b in zip(ref.model.parameters(), fast.model.parameters()):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)
    assert ref.state.optimizer.param_groups[0]["lr"] == pytest.approx(fast.state.optimizer.param_groups[0]["lr"])


def test_a_numpy_run_learns_like_autograd_and_every_moment_fires():
    class Moments(Callback):
        def __init__(self) -> None:
            self.seen: dict[str, int] = {}

        def _count(self, name: str) -> None:
            self.seen[name] = self.seen.get(name, 0) + 1

        def on_step(self, runner, step) -> bool:
            self._count("step")
            return True

        def on_rollout_end(self, runner, rollout) -> None:
            self._count("rollout_end")

        def on_optimizer_step(self, event) -> None:
            self._count("optimizer_step")

        def on_iteration_end(self, runner, stats) -> bool:
            self._count("iteration_end")
            return True

    seen = {}
    finals = {}
    for backend in ("autograd", "numpy"):
        r = load_recipe("infoplane-ppo", ["rollout.steps_per_env=256", "train.total_steps=2048", f"network.backend={backend}"])
        cb = Moments()
        t = Trainer(r, "CartPole-v1", seed=0, callbacks=[cb])
        t.learn()
        seen[backend], finals[backend] = cb.seen, [p.detach().clone() for p in t.model.parameters()]
    assert seen["numpy"] == seen["autograd"] and seen["numpy"]["optimizer_step"] == 8 * 4 * 10
    for a, b in zip(finals["autograd"], finals["numpy"]):
        torch.testing.assert_close(b, a, rtol=1e-3, atol=1e-4)  # 320 steps of float32 rounding apart


@pytest.mark.parametrize("extra,match", [
    (["network.shared=true"], "network.shared=true"),
    (["value.optimizer=separate"], "value.optimizer=separate"),
    (["objective.kind=kl_penalty"], "objective.kind=kl_penalty"),
    (["network.activation=elu"], "ELU layer"),
])
def test_numpy_backend_refuses_what_it_cannot_run_in_one_line(extra, match):
    with pytest.raises(ValueError, match=match) as e:
        _learner(DISCRETE, extra, "numpy")
    assert "\n" not in str(e.value) and "network.backend=auto" in str(e.value)
    assert _learner(DISCRETE, extra, "auto").state.numpy_step is None  # auto: autograd there
    assert _learner(DISCRETE, [], "auto").state.numpy_step is not None  # ... and NumPy where it can run


def test_backend_is_a_recipe_key_with_choices():
    from reciperl.recipe import RecipeError

    with pytest.raises(RecipeError, match="network.backend"):
        load_recipe("ppo", ["network.backend=jax"])


def test_numpy_adam_continues_torchs_state_after_a_resume():
    """The clip + Adam step works on views of torch's optimiser state: a state loaded from a checkpoint
    (new tensors) is the one it steps, exactly as the autograd path's torch optimiser does."""
    ref, fast = _learner(DISCRETE, [], "autograd"), _learner(DISCRETE, [], "numpy")
    b1, b2 = _batch(ref, seed=1), _batch(ref, seed=2)
    for lr in (ref, fast):
        update(lr.model, b1, lr.recipe, lr.state, None, lr)
    again = _learner(DISCRETE, [], "numpy")
    buf = io.BytesIO()
    torch.save(fast.state_dict(), buf)  # a checkpoint's round trip: new tensors
    buf.seek(0)
    again.load_state_dict(torch.load(buf, weights_only=True))
    for lr in (ref, fast, again):
        update(lr.model, b2, lr.recipe, lr.state, None, lr)
    for a, b, c in zip(ref.model.parameters(), fast.model.parameters(), again.model.parameters()):
        assert torch.equal(b, c)  # resumed = uninterrupted, bit for bit
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)
    st_ref = ref.state.optimizer.state_dict()["state"]
    st_fast = again.state.optimizer.state_dict()["state"]
    for k in st_ref:
        assert float(st_fast[k]["step"]) == float(st_ref[k]["step"]) == 2 * 3 * 4  # 2 updates x 3 epochs x 4 minibatches
        torch.testing.assert_close(st_fast[k]["exp_avg_sq"], st_ref[k]["exp_avg_sq"], rtol=1e-4, atol=1e-10)
