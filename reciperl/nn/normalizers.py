"""Running-moment normalisers that live inside the model (buffers in ``state_dict``).

Keeping the observation normaliser inside the policy module (as rsl_rl does) means it is saved with
every checkpoint, frozen for evaluation (updates are explicit calls, never a side effect of forward)
and exported with the ONNX / TorchScript graph.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor, nn


class RunningMeanStd(nn.Module):
    """Streaming mean / variance over the leading batch dimension (Chan et al. 1979 parallel merge).

    Standardising divides by ``max(sqrt(var + eps), std_floor)``. The floor (in the input's own units)
    bounds the gain ``1 / std`` of features that barely vary in the data the moments came from, e.g.
    an expert's states at a hover, where a yaw rate that is exactly 0 would otherwise get a gain of
    ``1 / sqrt(eps)`` = 10⁴ and turn the student's first small deviation into an input it never saw.
    ``std_floor = 0`` is the plain ``1 / sqrt(var + eps)``; where the floor does not bind, the result
    is the same to the bit.

    ``until > 0`` stops :meth:`update` once the moments hold that many samples (rsl_rl's
    ``EmpiricalNormalization(until=...)``): the standardisation is then fixed, so a policy fitted on
    those moments (an imitated one) keeps seeing its inputs as it was fitted on them. :meth:`merge`
    (an explicit reset and refit) is not affected.
    """

    #: ``x -> (mean, population variance, count)`` of a batch over every process of a data-parallel
    #: run (:meth:`reciperl.learn.distributed.DistContext.moments`); None: this process's batch alone
    batch_moments: Callable[[Tensor], tuple[Tensor, Tensor, float]] | None = None

    def __init__(self, shape: tuple[int, ...], eps: float = 1e-8, clip: float = 0.0, prior_count: float = 1e-4,
                 std_floor: float = 0.0, until: float = 0.0) -> None:
        super().__init__()
        if std_floor < 0:
            raise ValueError(f"std_floor={std_floor} must be >= 0 (0 = no floor)")
        if until < 0:
            raise ValueError(f"until={until} must be >= 0 (0 = never stop updating)")
        self.until = float(until)  # configuration, like std_floor
        self.eps = eps
        self.clip = clip
        # a plain attribute, not a buffer: it is configuration (the recipe's), and state_dicts saved
        # before it existed load unchanged
        self.std_floor = float(std_floor)
        # float64 moments: millions of merged samples in float32 drift visibly.
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        # a tiny prior of (mean 0, var 1) as in SB3: the first one-sample batch does not give var 0
        self.register_buffer("count", torch.full((), prior_count, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        if self.until > 0 and float(self.count) >= self.until:
            return
        x = x.reshape(-1, *self.mean.shape).to(torch.float64)
        if self.batch_moments is not None:
            b_mean, b_var, total = self.batch_moments(x)
            if total > 0:
                self.merge(b_mean, b_var, total)
            return
        n = x.shape[0]
        if n == 0:
            return
        b_mean = x.mean(0)
        b_var = x.var(0, unbiased=False)
        self.merge(b_mean, b_var, float(n))

    @torch.no_grad()
    def merge(self, b_mean: Tensor, b_var: Tensor, n: float) -> None:
        """Merge moments of another batch: the combined mean and population variance, exactly."""
        tot = self.count + n
        delta = b_mean - self.mean
        new_mean = self.mean + delta * (n / tot)
        m2 = self.var * self.count + b_var * n + delta.pow(2) * self.count * n / tot
        self.mean.copy_(new_mean)
        self.var.copy_(m2 / tot)
        self.count.copy_(tot)

    def std(self) -> Tensor:
        """The divisor of :meth:`forward`: ``max(sqrt(var + eps), std_floor)`` per dimension (float64)."""
        std = torch.sqrt(self.var + self.eps)
        return std.clamp(min=self.std_floor) if self.std_floor > 0 else std

    def forward(self, x: Tensor) -> Tensor:
        mean = self.mean.to(x.dtype)
        std = self.std().to(x.dtype)
        y = (x - mean) / std
        if self.clip > 0:
            y = y.clamp(-self.clip, self.clip)
        return y

    def inverse(self, y: Tensor) -> Tensor:
        """``mean + std * y``: back from standardised units (the value normaliser's output side)."""
        return y * self.std().to(y.dtype) + self.mean.to(y.dtype)


class RewardScaler(nn.Module):
    """Divide rewards by the running std of the discounted return (Engstrom et al. 2020, Alg. 1).

    No mean subtraction (it would change the sign of rewards, hence the optimal policy's incentives);
    the running return is reset at episode ends, as in SB3's VecNormalize and CleanRL.
    """

    def __init__(self, num_envs: int, gamma: float, clip: float = 10.0, eps: float = 1e-8) -> None:
        super().__init__()
        self.gamma = gamma
        self.clip = clip
        self.eps = eps
        self.rms = RunningMeanStd(())
        self.register_buffer("ret", torch.zeros(num_envs, dtype=torch.float64))

    @torch.no_grad()
    def forward(self, reward: Tensor, done: Tensor) -> Tensor:
        self.ret.mul_(self.gamma).add_(reward.to(torch.float64))
        self.rms.update(self.ret)
        scaled = reward / torch.sqrt(self.rms.var + self.eps).to(reward.dtype)
        self.ret.masked_fill_(done, 0.0)
        if self.clip > 0:
            scaled = scaled.clamp(-self.clip, self.clip)
        return scaled
