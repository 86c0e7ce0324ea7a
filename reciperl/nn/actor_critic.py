"""The actor-critic module: observation normaliser, actor, critic and the action distribution.

The normaliser is a submodule, so its statistics travel with ``state_dict`` (checkpoints) and with
the exported graph; it is updated only by explicit :meth:`ActorCritic.update_normalizer` calls during
collection, so evaluation and optimisation see frozen statistics.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from reciperl.nn.distributions import Bernoulli, Categorical, DiagGaussian, MultiCategorical
from reciperl.nn.encoders import ImageBlock, ImageEncoder
from reciperl.nn.flat import zero_grad as _flat_zero_grad
from reciperl.nn.init import init_linear
from reciperl.nn.mlp import functional_forward, mlp
from reciperl.nn.normalizers import RunningMeanStd
from reciperl.recipe.config import CodeLevelConfig, NetworkConfig, NoiseConfig


class ActorCritic(nn.Module):
    """Separate (or shared-trunk) MLP actor and critic over a flat observation vector.

    With ``net.encoder == "cnn"`` each trunk (actor, critic; one if shared) starts with its own
    :class:`~reciperl.nn.encoders.ImageEncoder` over the observation's ``image`` block.
    """

    def __init__(
        self,
        obs_dim: int,
        dist: Categorical | MultiCategorical | Bernoulli | DiagGaussian,
        net: NetworkConfig,
        noise: NoiseConfig,
        code: CodeLevelConfig,
        image: ImageBlock | None = None,
        actor_index: list[int] | None = None,
        critic_index: list[int] | None = None,
    ) -> None:
        super().__init__()
        if net.encoder == "cnn" and image is None:
            raise ValueError("network.encoder=cnn needs the observation's image block (the env's obs_layout / obs_shapes)")
        if net.shared and actor_index != critic_index:
            raise ValueError("network.shared=true needs actor and critic to read the same observation groups "
                             "(set network.critic_obs equal to network.actor_obs, or network.shared=false)")
        self.obs_dim = obs_dim
        self.dist = dist
        self.shared = net.shared
        # one per-dimension normaliser over the whole observation: each input's statistics are those
        # of its own dimensions, exactly as separate normalisers per input would keep them
        self.obs_norm = RunningMeanStd((obs_dim,), eps=code.obs_norm_eps, clip=code.obs_norm_clip,
                                       std_floor=code.obs_norm_std_floor, until=code.obs_norm_until) if code.obs_norm else None
        # observation groups (network.actor_obs / critic_obs): which dimensions each network reads
        self.register_buffer("actor_index", None if actor_index is None else torch.as_tensor(actor_index, dtype=torch.long))
        self.register_buffer("critic_index", None if critic_index is None else torch.as_tensor(critic_index, dtype=torch.long))
        self._select_actor, self._select_critic = actor_index is not None, critic_index is not None  # plain flags: the hot path skips buffer lookups
        out = dist.dim if isinstance(dist, DiagGaussian) else dist.param_dim  # the Gaussian's log-std is not a head output
        self.actor_trunk, d = self._trunk(obs_dim, net, image, actor_index)
        self.actor_head = init_linear(nn.Linear(d, out), net.init, net.policy_head_gain, net.zero_bias)
        if self.shared:
            self.critic_trunk = None
        else:
            self.critic_trunk, d = self._trunk(obs_dim, net, image, critic_index)
        self.critic_head = init_linear(nn.Linear(d, 1), net.init, net.value_head_gain, net.zero_bias)
        # value-target normalisation: the head predicts standardised returns; value() maps back
        self.value_norm = RunningMeanStd(()) if getattr(code, "value_norm", False) else None
        self.std_mode = noise.std_mode
        self.log_std_min, self.log_std_max = noise.log_std_min, noise.log_std_max
        if isinstance(dist, DiagGaussian):
            log_std = torch.full((dist.dim,), math.log(noise.std_init))
            if noise.std_mode == "learned":
                self.log_std = nn.Parameter(log_std)
            else:
                # fixed / annealed: a buffer the runner sets; it gets no gradient by construction
                self.register_buffer("log_std", log_std)

    @staticmethod
    def _trunk(obs_dim: int, net: NetworkConfig, image: ImageBlock | None, index: list[int] | None = None) -> tuple[nn.Sequential, int]:
        if index is not None:
            obs_dim = len(index)
            image = _select_block(image, index) if image is not None else None
        if net.encoder != "cnn":
            return mlp(obs_dim, net.hidden, net.activation, net.init, net.hidden_gain, net.zero_bias)
        if image is None:
            raise ValueError("network.encoder=cnn: this network's observation groups do not include the image block")
        enc = ImageEncoder(obs_dim, image, net.cnn_filters, net.cnn_kernels, net.cnn_strides, net.cnn_activation,
                           net.init, net.hidden_gain, net.zero_bias, net.cnn_impl, net.cnn_periodic_padding)
        body, d = mlp(enc.out_dim, net.hidden, net.activation, net.init, net.hidden_gain, net.zero_bias)
        return nn.Sequential(enc, *body), d

    def zero_grad(self, set_to_none: bool = True) -> None:
        """torch's ``zero_grad``, but gradients that are :class:`~reciperl.nn.flat.FlatParameters` views (a
        learner's) are zeroed in place: set to None they would silently leave the flat buffer the optimiser steps."""
        _flat_zero_grad(self, set_to_none)

    # -- parameter groups (separate optimisers and gradient-clip scopes need them) --
    def policy_parameters(self) -> list[nn.Parameter]:
        ps = list(self.actor_trunk.parameters()) + list(self.actor_head.parameters())
        if isinstance(getattr(self, "log_std", None), nn.Parameter):
            ps.append(self.log_std)
        return ps

    def value_parameters(self) -> list[nn.Parameter]:
        trunk = [] if self.critic_trunk is None else list(self.critic_trunk.parameters())
        return trunk + list(self.critic_head.parameters())

    def policy_modules(self) -> list[nn.Module]:
        return [self.actor_trunk, self.actor_head]

    def value_modules(self) -> list[nn.Module]:
        return ([] if self.critic_trunk is None else [self.critic_trunk]) + [self.critic_head]

    # -- forward pieces --
    def normalize(self, obs: Tensor) -> Tensor:
        """Standardise with the running moments (frozen here). An observation shorter than the model's
        input (an env's plain observation, when the model was trained with its global state appended
        as the ``state`` group) is standardised by the moments of its own leading dimensions; the
        actor then reads it as long as it reads no ``state`` dimension."""
        if self.obs_norm is None:
            return obs
        if torch.jit.is_tracing():  # export traces the full input (a shape comparison would be baked in)
            return self.obs_norm(obs)
        d = obs.shape[-1]
        if d == self.obs_dim:
            return self.obs_norm(obs)
        n = self.obs_norm
        y = (obs - n.mean[:d].to(obs.dtype)) / n.std()[:d].to(obs.dtype)
        return y.clamp(-n.clip, n.clip) if n.clip > 0 else y

    @torch.no_grad()
    def update_normalizer(self, obs: Tensor) -> None:
        if self.obs_norm is not None:
            self.obs_norm.update(obs)

    def _dist_params(self, h_actor: Tensor) -> Tensor:
        out = F.linear(h_actor, self.actor_head.weight, self.actor_head.bias)
        if isinstance(self.dist, DiagGaussian):
            log_std = self.log_std.clamp(self.log_std_min, self.log_std_max)
            out = torch.cat([out, log_std.expand_as(out)], -1)
        return out

    def _actor_in(self, x: Tensor) -> Tensor:
        return x.index_select(-1, self.actor_index) if self._select_actor else x

    def _critic_in(self, x: Tensor) -> Tensor:
        if self.shared:
            return self._actor_in(x)
        return x.index_select(-1, self.critic_index) if self._select_critic else x

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """``(distribution parameters, raw value)`` for raw observations (see :meth:`value_raw`)."""
        x = self.normalize(obs)
        h = functional_forward(self.actor_trunk, self._actor_in(x))
        params = self._dist_params(h)
        hv = h if self.critic_trunk is None else functional_forward(self.critic_trunk, self._critic_in(x))
        return params, self._value_head(hv)

    def _value_head(self, hv: Tensor) -> Tensor:
        return F.linear(hv, self.critic_head.weight, self.critic_head.bias).squeeze(-1)

    def dist_params(self, obs: Tensor) -> Tensor:
        return self._dist_params(functional_forward(self.actor_trunk, self._actor_in(self.normalize(obs))))

    def value_raw(self, obs: Tensor) -> Tensor:
        """The critic head's output: the value, in standardised units when ``code_level.value_norm``."""
        trunk = self.actor_trunk if self.critic_trunk is None else self.critic_trunk
        return self._value_head(functional_forward(trunk, self._critic_in(self.normalize(obs))))

    def value(self, obs: Tensor) -> Tensor:
        """V(s) in return units (what bootstrapping and advantage estimation use)."""
        return self.denormalize_value(self.value_raw(obs))

    def denormalize_value(self, v: Tensor) -> Tensor:
        return v if self.value_norm is None else self.value_norm.inverse(v)

    def rollout_sampler(self, generator: torch.Generator | None = None):  # noqa: ANN201 - a closure
        """A per-step action sampler for collection, with everything constant over a rollout hoisted.

        The policy is fixed during collection, so the Gaussian std is computed once here instead of
        per step; the per-step work is the actor trunk, its head and the noise. Samples are exactly
        those of :meth:`dist.sample` applied to :meth:`dist_params`.
        """
        trunk, head, noise = self.actor_trunk, self.actor_head, self.rollout_noise(generator)

        def sample(obs: Tensor) -> Tensor:
            return noise(F.linear(functional_forward(trunk, self._actor_in(self.normalize(obs))), head.weight, head.bias))

        return sample

    def rollout_noise(self, generator: torch.Generator | None = None):  # noqa: ANN201 - a closure
        """The sampling half of :meth:`rollout_sampler`: the actor head's output (Gaussian mean or logits) -> actions.

        Self-play's fused rollout (:mod:`reciperl.nn.fused`) computes the heads of several models at
        once and samples each with its own model's noise and generator here.
        """
        if isinstance(self.dist, DiagGaussian):
            std = self.log_std.detach().clamp(self.log_std_min, self.log_std_max).exp()
            return lambda mean: mean + std * torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        dist = self.dist
        return lambda logits: dist.sample(logits, generator)

    # -- activations (analysis): module calls, so forward hooks run; the fast paths above skip them --
    def actor_activations(self, obs: Tensor) -> list[Tensor]:
        """Every hidden layer's output of the actor, in order, for raw observations ``[B, D]``.

        One entry per hidden layer (after its activation; a CNN encoder's feature vector first when
        there is one); the head's output is :meth:`dist_params`. Used by analyses such as the
        Information Plane; training never calls it.
        """
        return _trunk_activations(self.actor_trunk, self._actor_in(self.normalize(obs)))

    def critic_activations(self, obs: Tensor) -> list[Tensor]:
        """Every hidden layer's output of the critic (the actor's trunk when ``network.shared``)."""
        return _trunk_activations(self.actor_trunk if self.critic_trunk is None else self.critic_trunk, self._critic_in(self.normalize(obs)))

    def act_deterministic(self, obs: Tensor) -> Tensor:
        """Gaussian mean, categorical argmax (per component) or Bernoulli p > 1/2: the evaluation and export policy."""
        return self.dist.mode(self.dist_params(obs))


def _select_block(image: ImageBlock, index: list[int]) -> ImageBlock | None:
    """The image block's place in a selection of observation dimensions (None when it is not selected)."""
    pos = {d: i for i, d in enumerate(index)}
    if image.start not in pos:
        return None
    start = pos[image.start]
    if index[start : start + image.stop - image.start] != list(range(image.start, image.stop)):
        raise ValueError(f"image block {image.name!r} is only partly in this network's observation groups")
    return ImageBlock(image.name, start, start + image.stop - image.start, image.shape, image.periodic)


def _trunk_activations(trunk: nn.Sequential, x: Tensor) -> list[Tensor]:
    outs: list[Tensor] = []
    for m in trunk:
        x = m(x)
        if type(m) is not nn.Linear:  # an activation (or the CNN encoder) closes a layer
            outs.append(x)
    return outs


class DeterministicPolicy(nn.Module):
    """Normaliser + actor + deterministic head as one graph, for export (ONNX / TorchScript)."""

    def __init__(self, model: ActorCritic) -> None:
        super().__init__()
        self.model = model

    def forward(self, obs: Tensor) -> Tensor:
        return self.model.act_deterministic(obs)
