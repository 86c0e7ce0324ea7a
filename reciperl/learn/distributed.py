"""Data-parallel training over ``torch.distributed``: which rank this process is, and the few reductions a run needs.

Under ``torchrun --nproc_per_node N -m reciperl train ...`` every process (rank) steps its share of
the envs and runs the same update on its share of the batch; the ranks agree on everything that
decides the update, so every rank holds the same weights after every step:

* gradients are averaged over the ranks (:meth:`DistContext.mean_`) before gradient clipping and the
  optimiser step: each rank's loss is a mean over an equal share of the minibatch, so the average is
  the gradient of the loss over the global minibatch;
* running moments (observation normaliser, value-target normaliser, reward scaler) merge every
  rank's batch moments (:meth:`DistContext.moments`), and advantage standardisation uses the global
  mean and standard deviation (:meth:`DistContext.standardize`);
* the KL measures that drive early stopping, the KL-adaptive learning rate and the adaptive KL
  penalty are global means.

:class:`DistContext` with ``world_size == 1`` (no ``torchrun``, or one process) is never consulted:
the learner keeps ``None`` instead and the single-process path runs exactly as before, bit for bit.
The backend is chosen from the run's device: NCCL for CUDA, Gloo for the CPU.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

#: whether :func:`context` started this process's group (then :func:`shutdown` ends it)
_STARTED = False


class DistributedError(ValueError):
    """A data-parallel run asked for something it cannot do (one line naming the fix)."""


@dataclass(frozen=True)
class DistContext:
    """This process's place in a data-parallel run (``world_size == 1``: not distributed)."""

    world_size: int = 1  # processes in the run (torchrun's WORLD_SIZE)
    rank: int = 0  # this process's index; rank 0 alone writes the run directory
    local_rank: int = 0  # index on this node (the CUDA device of an NCCL run)

    @property
    def active(self) -> bool:
        """Whether this is a data-parallel run of more than one process."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Whether this process writes the run directory, logs and checkpoints."""
        return self.rank == 0

    # ------------------------------------------------------------------ the split of a run
    def shard(self, total: int, option: str = "rollout.num_envs") -> int:
        """This rank's share of ``total`` (envs); refuses a total the ranks cannot share evenly."""
        if total % self.world_size:
            raise DistributedError(f"{option}={total} is not divisible by the {self.world_size} ranks; set {option} "
                                   f"to a multiple of {self.world_size} (it counts the envs of all ranks together)")
        return total // self.world_size

    def env_seed(self, seed: int, local_envs: int) -> int:
        """The reset seed of this rank's envs: env ``i`` of rank ``r`` is global env ``r * local_envs + i``
        (envs seeded one per copy, ``seed + i``, then get exactly a single process's seeds)."""
        return seed + self.rank * local_envs

    def rank_seed(self, seed: int) -> int:
        """The seed of this rank's action-sampling and shuffling generator (rank 0: ``seed`` itself)."""
        if self.rank == 0:
            return seed
        import numpy as np

        return int(np.random.SeedSequence([seed, self.rank]).generate_state(1, np.uint64)[0] >> 1)

    # ------------------------------------------------------------------ reductions (every rank calls them)
    def mean_(self, t: Tensor) -> Tensor:
        """Average ``t`` over the ranks, in place (the sum is reduced, then divided: identical on every rank)."""
        torch.distributed.all_reduce(t)
        return t.div_(self.world_size)

    def mean(self, t: Tensor) -> Tensor:
        """The average of ``t`` over the ranks (a new tensor)."""
        return self.mean_(t.detach().clone())

    def moments(self, x: Tensor) -> tuple[Tensor, Tensor, float]:
        """Mean, population variance and count over every rank's rows of ``x`` (``[n, *shape]``, float64).

        Each rank contributes (n, mean, M2) of its rows; all are gathered and merged in rank order on
        every rank (Chan, Golub and LeVeque, *Updating Formulae and a Pairwise Algorithm for Computing
        Sample Variances*), so the result is the single-process batch moment up to rounding, and the
        same on every rank.
        """
        n = x.shape[0]
        mean = x.mean(0)
        m2 = (x - mean).pow(2).sum(0)
        mine = torch.cat([torch.full((1,), float(n), dtype=x.dtype, device=x.device), mean.reshape(-1), m2.reshape(-1)])
        parts = [torch.empty_like(mine) for _ in range(self.world_size)]
        torch.distributed.all_gather(parts, mine)
        g_mean, g_var, tot = merge_moments(parts, mean.numel())
        return g_mean.reshape(mean.shape), g_var.reshape(mean.shape), tot

    def standardize(self, x: Tensor, with_mean: bool, eps: float = 1e-8) -> Tensor:
        """Advantage standardisation with the global mean and (unbiased) standard deviation of ``x``'s ranks."""
        mean, var, n = self.moments(x.detach().to(torch.float64).reshape(-1, 1))
        if n < 2:
            return x - mean.to(x.dtype).reshape(()) if with_mean else x
        std = torch.sqrt(var * (n / (n - 1))).to(x.dtype).reshape(())
        return ((x - mean.to(x.dtype).reshape(())) if with_mean else x) / (std + eps)

    def barrier(self) -> None:
        """Wait until every rank is here (rank 0 has written what the others read next)."""
        torch.distributed.barrier()

    def all_gather_object(self, obj: Any) -> list[Any]:
        """Every rank's ``obj`` (picklable), in rank order, on every rank."""
        out: list[Any] = [None] * self.world_size
        torch.distributed.all_gather_object(out, obj)
        return out

    def any(self, flag: bool) -> bool:
        """Whether ``flag`` is true on some rank (a stop asked for on one rank stops them all)."""
        t = torch.tensor([1.0 if flag else 0.0], device=self.device)
        torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
        return bool(t.item() > 0)

    def broadcast_(self, t: Tensor) -> Tensor:
        """Rank 0's ``t`` on every rank, in place."""
        torch.distributed.broadcast(t, 0)
        return t

    def broadcast_object(self, obj: Any) -> Any:
        """Rank 0's ``obj`` (picklable) on every rank."""
        box = [obj]
        torch.distributed.broadcast_object_list(box, 0, device=self.device)
        return box[0]

    def gather_object(self, obj: Any) -> list[Any] | None:
        """Every rank's ``obj`` in rank order on rank 0 (None on the others)."""
        out: list[Any] | None = [None] * self.world_size if self.is_main else None
        torch.distributed.gather_object(obj, out, dst=0)
        return out

    @property
    def device(self) -> torch.device:
        """Where this rank's collective buffers live (NCCL needs CUDA tensors, Gloo CPU ones)."""
        if torch.distributed.is_initialized() and torch.distributed.get_backend() == "nccl":
            return torch.device("cuda", torch.cuda.current_device())
        return torch.device("cpu")


def merge_moments(parts: list[Tensor], k: int) -> tuple[Tensor, Tensor, float]:
    """Merge batches' moments ``[n, mean (k values), M2 (k values)]`` in order: the mean, population
    variance and count of all their rows together (the pairwise update of Chan, Golub and LeVeque:
    ``delta = mean_b - mean_a``, ``M2 = M2_a + M2_b + delta^2 n_a n_b / (n_a + n_b)``)."""
    tot = 0.0
    g_mean = torch.zeros(k, dtype=parts[0].dtype, device=parts[0].device)
    g_m2 = torch.zeros_like(g_mean)
    for p in parts:
        n_i, mean_i, m2_i = float(p[0]), p[1 : 1 + k], p[1 + k : 1 + 2 * k]
        if n_i == 0:
            continue
        new = tot + n_i
        delta = mean_i - g_mean
        g_mean = g_mean + delta * (n_i / new)
        g_m2 = g_m2 + m2_i + delta.pow(2) * (tot * n_i / new)
        tot = new
    return g_mean, g_m2 / max(tot, 1.0), tot


def context(device: str | torch.device = "cpu") -> DistContext:
    """This process's :class:`DistContext`, initialising the process group under ``torchrun`` if needed.

    A process group the caller initialised is used as it is. Otherwise ``WORLD_SIZE > 1`` (torchrun
    sets it, with ``RANK``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``) starts one: NCCL when
    ``device`` is CUDA, Gloo on the CPU. Without either, a single-process context.
    """
    import torch.distributed as dist

    if not dist.is_available():
        return DistContext()
    local = int(os.environ.get("LOCAL_RANK", "0") or 0)
    if not dist.is_initialized():
        world = int(os.environ.get("WORLD_SIZE", "1") or 1)
        if world <= 1:
            return DistContext()
        missing = [k for k in ("RANK", "MASTER_ADDR", "MASTER_PORT") if k not in os.environ]
        if missing:
            raise DistributedError(f"WORLD_SIZE={world} but {', '.join(missing)} not set; launch with torchrun "
                                   "(torchrun --nproc_per_node N -m reciperl train ...)")
        cuda = torch.device(device).type == "cuda"
        if cuda:
            torch.cuda.set_device(local)
        dist.init_process_group(backend="nccl" if cuda else "gloo")
        global _STARTED
        _STARTED = True
    if dist.get_world_size() <= 1:
        return DistContext()
    return DistContext(dist.get_world_size(), dist.get_rank(), local)


def launched() -> bool:
    """Whether this process is one of several of a data-parallel run (torchrun's ``WORLD_SIZE > 1``,
    or a process group of more than one), without starting anything."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return dist.get_world_size() > 1
    return int(os.environ.get("WORLD_SIZE", "1") or 1) > 1


def shutdown() -> None:
    """Leave the process group that :func:`context` started (the end of a ``torchrun`` command); a group
    the caller initialised is the caller's to destroy."""
    import torch.distributed as dist

    global _STARTED
    if _STARTED and dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()
    _STARTED = False


__all__ = ["DistContext", "DistributedError", "context", "launched", "merge_moments", "shutdown"]
