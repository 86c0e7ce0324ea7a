"""Action distributions as plain tensor functions.

``torch.distributions`` validates and allocates on every call; on small networks that overhead is a
large share of a PPO update, so the two families we need are written out directly. Each family maps
the actor's raw output ("distribution parameters", stored with the rollout for analytic KL) to
log-probabilities, entropies, samples and the deterministic action.
"""

from __future__ import annotations

import math

import torch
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

    def kl(self, old: Tensor, new: Tensor) -> Tensor:
        return categorical_kl(old, new)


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
