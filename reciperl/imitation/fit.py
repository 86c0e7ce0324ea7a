"""Supervised fitting of a policy to labelled states: minibatch epochs, validation split, early stopping.

The validation split holds out blocks of consecutive states of an episode (neighbouring states are
near copies: a per-state split would measure memorisation). Early stopping keeps the weights of the epoch with the lowest validation loss and stops
after ``patience`` epochs without improvement. All randomness (split, shuffles) comes from the
caller's generator, so a fit is deterministic given it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from reciperl.imitation.loss import imitation_loss
from reciperl.learn.callbacks import OptimizerStep
from reciperl.nn.flat import FlatParameters
from reciperl.recipe.config import ImitationConfig


@dataclass
class FitResult:
    """What one fit did."""

    epochs: int  #: epochs run
    best_epoch: int  #: epoch whose weights were kept (1-based; 0 = none improved on the start)
    train_loss: float  #: mean training loss of the last epoch
    val_loss: float  #: best validation loss (nan without a validation split)
    samples: int  #: training samples per epoch
    seconds: float  #: wall time of the fit
    history: list[dict[str, float]] = field(default_factory=list)  #: per epoch: train/val loss (and accuracy)

    @property
    def samples_per_s(self) -> float:
        return self.samples * self.epochs / self.seconds if self.seconds > 0 else float("nan")


#: consecutive states of an episode held out together by the validation split
VAL_BLOCK = 25


def split_episodes(episode: Tensor, val_fraction: float, generator: torch.Generator, block: int = VAL_BLOCK) -> tuple[Tensor, Tensor]:
    """(train indices, validation indices): blocks of ``block`` consecutive states of one episode are
    held out together, a ``val_fraction`` of the blocks (at least one, never all).

    Blocks rather than single states because neighbours in an episode are near copies (a per-state
    split measures memorisation); blocks rather than whole episodes because a dataset of a few long
    expert episodes and many short learner ones would otherwise put most of its states on one side.
    """
    n = int(episode.shape[0])
    if val_fraction <= 0 or n < 2:
        return torch.arange(n), torch.zeros(0, dtype=torch.long)
    order = torch.argsort(episode, stable=True)  # time order within each episode is kept
    _, counts = torch.unique_consecutive(episode[order], return_counts=True)
    starts = torch.repeat_interleave(torch.cumsum(counts, 0) - counts, counts)
    pos = torch.empty_like(episode)
    pos[order] = torch.arange(n) - starts
    blocks = torch.unique(episode * (int(pos.max()) // block + 1) + pos // block, return_inverse=True)[1]
    nb = int(blocks.max()) + 1
    if nb < 2:
        blocks, nb = torch.arange(n), n
    k = min(nb - 1, max(1, round(val_fraction * nb)))
    held = torch.zeros(nb, dtype=torch.bool)
    held[torch.randperm(nb, generator=generator)[:k]] = True
    mask = held[blocks]
    return (~mask).nonzero().squeeze(-1), mask.nonzero().squeeze(-1)


def refit_normalizer(model: torch.nn.Module, obs: Tensor) -> None:
    """Observation moments from the whole dataset (not accumulated over refits, which would count old data twice)."""
    norm = getattr(model, "obs_norm", None)
    if norm is not None:
        norm.mean.zero_()
        norm.var.fill_(1.0)
        norm.count.fill_(1e-4)
        norm.update(obs)


@torch.no_grad()
def _eval_loss(model: torch.nn.Module, obs: Tensor, target: Tensor, cfg: ImitationConfig, batch: int = 65536) -> dict[str, float]:
    tot: dict[str, float] = {}
    n = obs.shape[0]
    for s in range(0, n, batch):
        _, parts = imitation_loss(model, obs[s:s + batch], target[s:s + batch], cfg.loss)
        w = min(batch, n - s) / n
        for k, v in parts.items():
            tot[k] = tot.get(k, 0.0) + float(v) * w
    return tot


@dataclass
class SupervisedBatch:
    """The minibatch of one supervised step (what ``on_optimizer_step`` gets as ``event.minibatch``)."""

    obs: Tensor  #: raw observations [B, D]
    expert_actions: Tensor  #: the expert's labels [B, ...]

    def __len__(self) -> int:
        return int(self.obs.shape[0])


def fit(model: torch.nn.Module, flat: FlatParameters, optimizer: torch.optim.Optimizer, obs: Tensor, target: Tensor,
        episode: Tensor, cfg: ImitationConfig, generator: torch.Generator, callbacks: Any = None,
        learner: Any = None) -> FitResult:
    """Fit ``model``'s policy (its parameters live in ``flat``, which ``optimizer`` steps) to ``target``.

    ``obs`` [N, D] raw observations, ``target`` the expert's actions, ``episode`` [N] episode ids for the
    validation split; everything on the model's device. ``callbacks`` (a
    :class:`~reciperl.learn.callbacks.CallbackList`) get ``on_optimizer_step`` after every step
    (``which="supervised"``, ``stats["loss"]``, and the flat policy gradient for callbacks that want
    gradients), naming ``learner``.
    """
    listen = callbacks is not None and callbacks.has("on_optimizer_step")
    grads_wanted = listen and callbacks.wants_gradients
    t0 = time.perf_counter()
    tr, va = split_episodes(episode.cpu(), cfg.val_fraction, generator_cpu(generator))
    tr, va = tr.to(obs.device), va.to(obs.device)
    refit_normalizer(model, obs[tr])
    x_tr, y_tr, x_va, y_va = obs[tr], target[tr], obs[va], target[va]
    n = x_tr.shape[0]
    bs = min(cfg.batch_size, n)
    best_loss, best_epoch, best = float("inf"), 0, flat.data.clone()
    history: list[dict[str, float]] = []
    since, epoch, train_loss = 0, 0, float("nan")
    for epoch in range(1, cfg.epochs + 1):
        perm = torch.randperm(n, generator=generator, device=generator.device).to(obs.device)
        total, seen = 0.0, 0
        for k, s in enumerate(range(0, n - bs + 1, bs)):  # full minibatches only: a tiny last one would be a noisy step
            idx = perm[s:s + bs]
            loss, _ = imitation_loss(model, x_tr[idx], y_tr[idx], cfg.loss, cfg.entropy_coef, cfg.l2)
            flat.zero_grad()
            loss.backward()
            grads = {"policy": flat.grad.clone()} if grads_wanted else None
            optimizer.step()
            if listen:
                callbacks.on_optimizer_step(OptimizerStep(learner, model, SupervisedBatch(x_tr[idx], y_tr[idx]),  # type: ignore[arg-type]
                                                          "supervised", epoch - 1, k, {"loss": loss.detach()}, grads,
                                                          n // bs, cfg.epochs))  # full minibatches; at most cfg.epochs
            total += float(loss.detach()) * bs
            seen += bs
        train_loss = total / max(seen, 1)
        row = {"epoch": epoch, "train_loss": train_loss}
        if x_va.shape[0]:
            ev = _eval_loss(model, x_va, y_va, cfg)
            row["val_loss"] = ev["data"]
            if "accuracy" in ev:
                row["val_accuracy"] = ev["accuracy"]
            if ev["data"] < best_loss:
                best_loss, best_epoch, since = ev["data"], epoch, 0
                best.copy_(flat.data)
            else:
                since += 1
        history.append(row)
        if cfg.patience and x_va.shape[0] and since >= cfg.patience:
            break
    if x_va.shape[0] and best_epoch > 0:
        with torch.no_grad():
            flat.data.copy_(best)  # the views of the model's parameters share this buffer
    return FitResult(epoch, best_epoch if x_va.shape[0] else epoch, train_loss,
                     best_loss if x_va.shape[0] else float("nan"), n, time.perf_counter() - t0, history)


def generator_cpu(g: torch.Generator) -> torch.Generator:
    """The generator itself when on the CPU; else a CPU generator seeded from it (index draws are CPU-side)."""
    if g.device.type == "cpu":
        return g
    seed = int(torch.randint(0, 2**62, (1,), generator=g, device=g.device).item())
    return torch.Generator().manual_seed(seed)


__all__ = ["FitResult", "SupervisedBatch", "fit", "refit_normalizer", "split_episodes"]
