"""Fitting: the block validation split, early stopping keeps the best epoch, determinism."""

import gymnasium as gym
import numpy as np
import torch

from reciperl.imitation.fit import fit, split_episodes
from reciperl.learn.learner import Learner
from reciperl.optim.factory import make_optimizer
from reciperl.recipe import load_recipe


def test_split_holds_out_blocks_of_consecutive_states_never_all():
    episode = torch.cat([torch.zeros(500, dtype=torch.long), torch.arange(1, 11).repeat_interleave(20)])
    tr, va = split_episodes(episode, 0.2, torch.Generator().manual_seed(0))
    assert len(tr) + len(va) == 700 and not set(tr.tolist()) & set(va.tolist())
    assert 0.1 < len(va) / 700 < 0.3  # about the fraction of blocks, not one giant episode
    tr, va = split_episodes(torch.zeros(10, dtype=torch.long), 0.5, torch.Generator().manual_seed(0))
    assert len(va) >= 1 and len(tr) >= 1
    tr, va = split_episodes(episode, 0.0, torch.Generator())
    assert len(va) == 0 and len(tr) == 700


def _problem(seed=0, overrides=()):
    r = load_recipe("bc", ["imitation.epochs=30", "imitation.patience=3", *overrides])
    torch.manual_seed(seed)  # the initial weights
    L = Learner(r, gym.spaces.Box(-1, 1, (4,), np.float32), gym.spaces.Discrete(2), 1, seed=seed)
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(800, 4, generator=g)
    target = (obs @ torch.tensor([1.0, -2.0, 0.5, 3.0]) > 0).long()
    episode = torch.arange(800) // 40
    opt = make_optimizer("adam", [L.state.policy_flat.param], r.lr.lr, 1e-8)
    return r, L, opt, obs, target, episode, g


def test_fit_learns_stops_early_and_keeps_the_best_epoch():
    r, L, opt, obs, target, episode, g = _problem()
    res = fit(L.model, L.state.policy_flat, opt, obs, target, episode, r.imitation, g)
    assert 1 <= res.best_epoch <= res.epochs <= 30
    vals = [h["val_loss"] for h in res.history]
    assert res.val_loss == min(vals) == vals[res.best_epoch - 1]
    if res.epochs < 30:  # stopped early: patience epochs without improvement after the best one
        assert res.epochs - res.best_epoch == 3
    acc = (L.model.act_deterministic(obs) == target).float().mean()
    assert acc > 0.95


def test_fit_is_deterministic_given_the_generator():
    a = _problem(seed=3)
    b = _problem(seed=3)
    fit(a[1].model, a[1].state.policy_flat, a[2], *a[3:6], a[0].imitation, a[6])
    fit(b[1].model, b[1].state.policy_flat, b[2], *b[3:6], b[0].imitation, b[6])
    assert torch.equal(a[1].state.policy_flat.data, b[1].state.policy_flat.data)


def test_supervised_steps_carry_the_fits_layout():
    from reciperl.learn.callbacks import Callback, CallbackList

    class Layout(Callback):
        def __init__(self):
            self.seen = []

        def on_optimizer_step(self, event):
            self.seen.append((event.which, event.epoch, event.index, event.steps_per_epoch, event.epochs))

    r, L, opt, obs, target, episode, g = _problem(overrides=["imitation.patience=100", "imitation.epochs=2"])
    c = Layout()
    res = fit(L.model, L.state.policy_flat, opt, obs, target, episode, r.imitation, g, CallbackList([c]), L)
    (k,) = {s[3] for s in c.seen}  # one layout for the whole fit
    assert {s[4] for s in c.seen} == {2} and res.epochs == 2
    for epoch in (0, 1):  # the announced steps are the full minibatches an epoch steps
        assert [s[2] for s in c.seen if s[1] == epoch] == list(range(k))


def test_bc_on_near_constant_expert_states_fits_and_tolerates_small_deviations():
    # an expert whose states barely vary in two of three inputs (a yaw rate that is exactly 0, a
    # gravity component at -1 +- 1e-4) and whose action depends on the third; the bc preset's std
    # floor keeps the student's first small deviation in those inputs (0.05) a small input
    g = torch.Generator().manual_seed(0)
    n = 200
    x = torch.randn(n, generator=g)
    obs = torch.stack([x, torch.zeros(n), -1 + 1e-4 * torch.randn(n, generator=g)], -1)
    target = torch.stack([0.5 * x, -0.25 * x], -1)
    episode = torch.arange(n) // 40
    off = obs[:40].clone()
    off[:, 1:] += 0.05
    results = {}
    for floor in (1.0, 0.0):
        r = load_recipe("bc", ["imitation.loss=mse", "imitation.epochs=20", "imitation.patience=20",
                               "imitation.batch_size=40", "lr.lr=0.01", f"code_level.obs_norm_std_floor={floor}"])
        torch.manual_seed(0)
        L = Learner(r, gym.spaces.Box(-np.inf, np.inf, (3,), np.float32), gym.spaces.Box(-1, 1, (2,), np.float32), 1, seed=0)
        res = fit(L.model, L.state.policy_flat, L.state.optimizer, obs, target, episode, r.imitation,
                  torch.Generator().manual_seed(1))
        with torch.no_grad():
            shift = (L.model.act_deterministic(off) - L.model.act_deterministic(obs[:40])).abs().max()
        results[floor] = (res.val_loss, float(shift))
    val, shift = results[1.0]
    assert val < 1e-3  # it fits the expert's actions
    assert shift < 0.1  # a 0.05 deviation of the constant inputs moves the action little
    assert results[0.0][1] > 5 * shift  # without the floor the same deviation is blown up by 1/sqrt(var + eps)
