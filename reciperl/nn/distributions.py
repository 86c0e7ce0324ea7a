"""Action distributions as plain tensor functions.

``torch.distributions`` validates and allocates on every call; on small networks that overhead is a
large share of a PPO update, so the families we need are written out directly. Each family maps
the actor's raw output ("distribution parameters", stored with the rollout for analytic KL) to
log-probabilities, entropies, samples and the deterministic action.

One family per kind of action space: :class:`Categorical` (Discrete), :class:`MultiCategorical`
(MultiDiscrete: independent categoricals), :class:`Bernoulli` (MultiBinary: independent binary
choices) and :class:`DiagGaussian` (Box). ``discrete`` says the actions are integers (stored as
``int64``); ``action_shape`` is the shape of one action.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from reciperl.trust_region.kl import categorical_kl, gaussian_kl

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


class Categorical:
    """Softmax policy over ``n`` actions; parameters are the logits."""

    discrete = True

    def __init__(self, n: int) -> None:
        self.n = n
        self.param_dim = n
        self.action_shape: tuple[int, ...] = ()

    def log_prob(self, logits: Tensor, actions: Tensor) -> Tensor:
        logp = torch.log_softmax(logits, -1)
        return logp.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)

    def entropy(self, logits: Tensor) -> Tensor:
        logp = torch.log_softmax(logits, -1)
        return -(logp.exp() * logp).sum(-1)

    def log_prob_entropy(self, logits: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
        """Both from one log-softmax (the update needs both every minibatch)."""
        logp = torch.log_softmax(logits, -1)
        return logp.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1), -(logp.exp() * logp).sum(-1)

    def sample(self, logits: Tensor, generator: torch.Generator | None = None) -> Tensor:
        # Gumbel-max: argmax(logits + G) with G = -log(E), E ~ Exp(1), is an exact sample of
        # softmax(logits); four elementwise ops, much cheaper than torch.multinomial per env step
        e = torch.empty_like(logits).exponential_(generator=generator)
        return (logits - e.log()).argmax(-1)

    def mode(self, logits: Tensor) -> Tensor:
        return logits.argmax(-1)

    def probs(self, logits: Tensor) -> Tensor:
        """The action probabilities ``[..., n]`` (what analyses record)."""
        return torch.softmax(logits, -1)

    def kl(self, old: Tensor, new: Tensor) -> Tensor:
        return categorical_kl(old, new)


class MultiCategorical:
    """Independent categoricals over ``nvec = (n_1, ..., n_k)`` choices; parameters are the ``sum(nvec)``
    logits, component after component.

    The joint probability of independent components is the product of theirs, so the log-probability
    and the entropy are sums over components (entropy is additive over independent variables), and
    so is the KL divergence. This is the factorised action distribution of multi-discrete control,
    as in "OpenAI Five" (Berner et al. 2019) and the "MultiCategorical" of Stable-Baselines3.
    """

    discrete = True

    def __init__(self, nvec: tuple[int, ...] | list[int]) -> None:
        self.nvec: tuple[int, ...] = tuple(int(n) for n in nvec)
        if not self.nvec or min(self.nvec) < 1:
            raise ValueError(f"MultiCategorical needs at least one component with >= 1 choice, got {self.nvec}")
        self.param_dim = sum(self.nvec)
        self.action_shape: tuple[int, ...] = (len(self.nvec),)

    def split(self, logits: Tensor) -> tuple[Tensor, ...]:
        """Each component's logits ``[..., n_i]``."""
        return torch.split(logits, self.nvec, dim=-1)

    def log_prob(self, logits: Tensor, actions: Tensor) -> Tensor:
        a = actions.long()
        return sum(torch.log_softmax(l, -1).gather(-1, a[..., i : i + 1]).squeeze(-1)
                   for i, l in enumerate(self.split(logits)))

    def entropy(self, logits: Tensor) -> Tensor:
        total = torch.zeros(logits.shape[:-1], device=logits.device, dtype=logits.dtype)
        for l in self.split(logits):
            logp = torch.log_softmax(l, -1)
            total = total - (logp.exp() * logp).sum(-1)
        return total

    def log_prob_entropy(self, logits: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
        """Both from one log-softmax per component."""
        a = actions.long()
        lp = torch.zeros(logits.shape[:-1], device=logits.device, dtype=logits.dtype)
        ent = torch.zeros_like(lp)
        for i, l in enumerate(self.split(logits)):
            logp = torch.log_softmax(l, -1)
            lp = lp + logp.gather(-1, a[..., i : i + 1]).squeeze(-1)
            ent = ent - (logp.exp() * logp).sum(-1)
        return lp, ent

    def sample(self, logits: Tensor, generator: torch.Generator | None = None) -> Tensor:
        # Gumbel-max per component (as Categorical.sample): one noise draw for all the logits
        e = torch.empty_like(logits).exponential_(generator=generator)
        return self.mode(logits - e.log())

    def mode(self, logits: Tensor) -> Tensor:
        return torch.stack([l.argmax(-1) for l in self.split(logits)], -1)

    def probs(self, logits: Tensor) -> Tensor:
        """Each component's action probabilities, concatenated as the logits are ``[..., sum(nvec)]``."""
        return torch.cat([torch.softmax(l, -1) for l in self.split(logits)], -1)

    def kl(self, old: Tensor, new: Tensor) -> Tensor:
        return sum(categorical_kl(o, n) for o, n in zip(self.split(old), self.split(new)))


class Bernoulli:
    """Independent binary choices over ``n`` components; parameters are the ``n`` logits ``l``
    (``p = sigmoid(l)`` is the probability of a 1).

    Per component, in logits: ``log p(1) = -softplus(-l)``, ``log p(0) = -softplus(l)`` and the
    entropy is ``softplus(l) - p l``; components are independent, so log-probabilities, entropies and
    KL divergences are sums over them (the factorised policy of "Simple Statistical Gradient-Following
    Algorithms for Connectionist Reinforcement Learning", Williams 1992, for Bernoulli units).
    """

    discrete = True

    def __init__(self, n: int) -> None:
        if int(n) < 1:
            raise ValueError(f"Bernoulli needs n >= 1 components, got {n}")
        self.n = int(n)
        self.param_dim = self.n
        self.action_shape: tuple[int, ...] = (self.n,)

    def log_prob(self, logits: Tensor, actions: Tensor) -> Tensor:
        # -BCE(l, a) = a log p + (1 - a) log(1 - p), computed stably from the logits
        a = actions.to(logits.dtype)
        return -F.binary_cross_entropy_with_logits(logits, a, reduction="none").sum(-1)

    def entropy(self, logits: Tensor) -> Tensor:
        return (F.softplus(logits) - torch.sigmoid(logits) * logits).sum(-1)

    def log_prob_entropy(self, logits: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
        return self.log_prob(logits, actions), self.entropy(logits)

    def sample(self, logits: Tensor, generator: torch.Generator | None = None) -> Tensor:
        u = torch.rand(logits.shape, generator=generator, device=logits.device, dtype=logits.dtype)
        return (u < torch.sigmoid(logits)).long()

    def mode(self, logits: Tensor) -> Tensor:
        return (logits > 0).long()  # p > 1/2; a tie (p = 1/2) picks 0

    def probs(self, logits: Tensor) -> Tensor:
        """Each component's probability of a 1 ``[..., n]``."""
        return torch.sigmoid(logits)

    def kl(self, old: Tensor, new: Tensor) -> Tensor:
        # KL = p0 (log p0 - log p1) + (1 - p0) (log(1 - p0) - log(1 - p1)), all logs from logits
        p0 = torch.sigmoid(old)
        lp0, lq0 = -F.softplus(-old), -F.softplus(old)
        lp1, lq1 = -F.softplus(-new), -F.softplus(new)
        return (p0 * (lp0 - lp1) + (1 - p0) * (lq0 - lq1)).sum(-1)


class DiagGaussian:
    """Diagonal Gaussian; parameters are ``[mean, log_std]`` concatenated on the last axis."""

    discrete = False

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self.param_dim = 2 * dim
        self.action_shape = (dim,)

    def split(self, params: Tensor) -> tuple[Tensor, Tensor]:
        return params[..., : self.dim], params[..., self.dim :]

    def log_prob(self, params: Tensor, actions: Tensor) -> Tensor:
        mean, log_std = self.split(params)
        z = (actions - mean) * torch.exp(-log_std)
        return (-0.5 * z.pow(2) - log_std - _LOG_SQRT_2PI).sum(-1)

    def entropy(self, params: Tensor) -> Tensor:
        _, log_std = self.split(params)
        return (log_std + 0.5 + _LOG_SQRT_2PI).sum(-1)

    def log_prob_entropy(self, params: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
        return self.log_prob(params, actions), self.entropy(params)

    def sample(self, params: Tensor, generator: torch.Generator | None = None) -> Tensor:
        mean, log_std = self.split(params)
        noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        return mean + torch.exp(log_std) * noise

    def mode(self, params: Tensor) -> Tensor:
        return self.split(params)[0]

    def kl(self, old: Tensor, new: Tensor) -> Tensor:
        m0, l0 = self.split(old)
        m1, l1 = self.split(new)
        return gaussian_kl(m0, l0.exp(), m1, l1.exp())
