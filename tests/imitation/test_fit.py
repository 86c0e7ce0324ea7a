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
