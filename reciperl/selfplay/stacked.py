"""Many policies of one side, each acting on its own envs, evaluated in a few batched forwards.

A tournament's vectorised env holds a different (attacker, defender) pair in every env: env ``e``
is played by attacker member ``m_a[e]`` and defender member ``m_d[e]``. :class:`StackedPolicies`
computes every env's deterministic action (the Gaussian mean, or the categorical argmax, of the
policy that plays it) without a Python loop over members:

- **Stacked MLP groups.** Trained :class:`~reciperl.nn.actor_critic.ActorCritic` policies with the same
  architecture (observation input, normaliser settings, actor observation group, hidden widths and
  activations, head, distribution) form one group. Their actor parameters are stacked along a
  leading member dimension (``W_l [M, in, out]``, ``b_l [M, 1, out]``, and the normaliser's mean and
  standard deviation ``[M, D]``). Each step the group's envs are sorted by member (a stable
  ``argsort``), scattered into a zero-padded ``[M, E_max, D]`` block (``E_max`` = the most envs any one
  member plays) and pushed through the actor as one ``torch.bmm`` (plus bias) per layer: one batched matmul per
  layer for all members. Measured on this project's 2-core CPU (100 members, 4096 envs, 256-128 ELU):
  as fast as a Python loop of per-member matmuls on contiguous slices with one thread (and 10× faster
  than that loop with two threads on a busy machine), faster than a loop over MKL-prepacked weights,
  and about 1.1–1.5× the time of one plain network over all envs. Gathering per-env weights
  ``W[m[e]]`` instead would copy ~0.5 GB per step. With the members spread evenly over the envs the
  padding is small.
- **Single groups.** Scripted controllers (the built-in combat experts) and any other policy
  (another network type, a plain callable) run as their own group: one call on that member's envs.

Observation adapters: every policy is given the observation layout it was trained on. On the combat
task (:mod:`reciperl.envs.drones.combat`) the env provides either the 35-value global state
(``observation=state``, the thesis "Autonomous Drone Control: A Reinforcement Learning Approach"
(Hansen), eq. 5) or the 21-value egocentric view; a policy that takes the other one is fed through an
adapter: ``egocentric`` (``egocentric_from_state`` of the side), ``state`` (the env's ``state()``), or
``egocentric+state`` (a 56-value input: the egocentric view with the global state appended). A policy
whose input none of these provides is refused in one line.

Outputs equal each policy's own ``act_deterministic`` on its envs up to float rounding (batched and
plain matmuls sum in different orders; ~1e-7). ``precision="bfloat16"`` runs the stacked layers in
bfloat16 (about 3× faster matmuls on CPUs with AMX / AVX-512 BF16), an approximation of the
policies, off by default.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, Callable, Protocol, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from reciperl.nn.mlp import _FUNCTIONAL

#: observation layouts a combat env provides, by size
STATE_DIM, EGO_DIM = 35, 21
#: adapters: how a policy's input is made from the env's observation (and global state)
ADAPTERS: tuple[str, ...] = ("obs", "egocentric", "state", "egocentric+state")
PRECISIONS: dict[str, torch.dtype] = {"float32": torch.float32, "bfloat16": torch.bfloat16}


def accepted_dims(policy: Any) -> tuple[int, ...]:
    """The observation sizes a policy declares (``accepted_dims``, ``observation_dim``, ``obs_dim`` or its space)."""
    dims = getattr(policy, "accepted_dims", None)
    if dims is None:
        d = getattr(policy, "observation_dim", None)
        if d is None:
            d = getattr(policy, "obs_dim", None)
        if d is None and getattr(policy, "observation_space", None) is not None:
            d = int(policy.observation_space.shape[0])
        dims = () if d is None else ((d,) if isinstance(d, int) else tuple(d))
    return tuple(int(x) for x in dims)


def choose_adapter(dims: Sequence[int], env_observation: str) -> tuple[str, int] | None:
    """``(adapter, input size)`` feeding a policy that takes ``dims`` from an env with ``env_observation``
    (``"state"``: 35 values, ``"egocentric"``: 21); ``None`` when no adapter provides any of ``dims``.

    The env's own observation is preferred; an empty ``dims`` (a policy that declares nothing) gets it.
    """
    env_dim = STATE_DIM if env_observation == "state" else EGO_DIM
    if not dims or env_dim in dims:
        return "obs", env_dim
    if EGO_DIM in dims:
        return "egocentric", EGO_DIM
    if STATE_DIM in dims:
        return "state", STATE_DIM
    if EGO_DIM + STATE_DIM in dims:
        return "egocentric+state", EGO_DIM + STATE_DIM
    return None


def _adapt(kind: str, obs: Tensor, state: Tensor | None, side: str, env_observation: str) -> Tensor:
    if kind == "obs":
        return obs
    from reciperl.envs.drones.combat import egocentric_from_state

    if kind == "egocentric":  # the env gives the state
        return egocentric_from_state(obs, side)
    if state is None:
        raise ValueError(f"the {kind!r} adapter needs the env's global state; pass state= to StackedPolicies")
    if kind == "state":
        return state
    ego = obs if env_observation == "egocentric" else egocentric_from_state(obs, side)
    return torch.cat((ego, state), -1)


# ---------------------------------------------------------------------------------- groups
class _Group(Protocol):
    """What a group of members provides: its members (global indices, local order), its adapter, ``act``."""

    members: list[int]
    adapter: str

    def act(self, x: Tensor, local: Tensor) -> Tensor: ...  # x [n, D_in], local [n] -> actions [n, ...]


class _Single(_Group):
    """One policy called on its own envs (a scripted controller, or any non-stackable policy)."""

    def __init__(self, member: int, policy: Callable[[Tensor], Tensor], adapter: str) -> None:
        self.members, self.policy, self.adapter = [member], policy, adapter

    def act(self, x: Tensor, local: Tensor) -> Tensor:
        return self.policy(x)


@dataclass(frozen=True)
class _Layer:
    weight: Tensor  # [M, in, out] (F.linear's weight, transposed)
    bias: Tensor  # [M, 1, out]
    act: Callable[[Tensor], Tensor] | None


class _StackedMLP(_Group):
    """ActorCritic actors of one architecture: stacked parameters, one ``bmm`` per layer."""

    def __init__(self, members: list[int], models: list[nn.Module], d_in: int, adapter: str, dtype: torch.dtype) -> None:
        self.members, self.adapter, self.dtype = members, adapter, dtype
        m0 = models[0]
        dev = m0.actor_head.weight.device
        norms = [m.obs_norm for m in models]
        self.normalize = norms[0] is not None
        if self.normalize:
            self.mean = torch.stack([n.mean[:d_in].to(torch.float32) for n in norms])[:, None, :]  # [M, 1, D]
            self.std = torch.stack([torch.sqrt(n.var[:d_in] + n.eps).to(torch.float32) for n in norms])[:, None, :]
            self.clip = float(norms[0].clip)
        self.index = None if getattr(m0, "actor_index", None) is None else m0.actor_index.to(dev)
        layers: list[_Layer] = []
        trunks = [list(m.actor_trunk) for m in models]
        for k, mod in enumerate(trunks[0]):
            if type(mod) is nn.Linear:
                w = torch.stack([t[k].weight.detach().t() for t in trunks]).to(dtype).contiguous()
                b = torch.stack([t[k].bias.detach() for t in trunks])[:, None, :].to(dtype)
                layers.append(_Layer(w, b, None))
            else:  # an activation closes the previous layer
                f = _FUNCTIONAL[type(mod)]
                if type(mod) is nn.ELU:
                    f = _elu if mod.alpha == 1.0 else partial(F.elu, alpha=mod.alpha)
                elif type(mod) is nn.LeakyReLU:
                    f = partial(F.leaky_relu, negative_slope=mod.negative_slope)
                layers[-1] = _Layer(layers[-1].weight, layers[-1].bias, f)
        heads = [m.actor_head for m in models]
        layers.append(_Layer(torch.stack([h.weight.detach().t() for h in heads]).to(dtype).contiguous(),
                             torch.stack([h.bias.detach() for h in heads])[:, None, :].to(dtype), None))
        self.layers = layers
        from reciperl.nn.distributions import Categorical

        self.categorical = isinstance(m0.dist, Categorical)

    def forward_padded(self, xp: Tensor) -> Tensor:
        """``[M, E, D_in]`` raw inputs -> ``[M, E, out]`` deterministic actions (mean, or argmax)."""
        h = xp
        if self.normalize:
            h = (h - self.mean) / self.std
            if self.clip > 0:
                h = h.clamp(-self.clip, self.clip)
        if self.index is not None:
            h = h.index_select(-1, self.index)
        h = h.to(self.dtype)
        for layer in self.layers:
            h = torch.bmm(h, layer.weight).add_(layer.bias)  # (baddbmm first copies the broadcast bias: slower)
            if layer.act is not None:
                h = layer.act(h)
        h = h.to(torch.float32)
        return h.argmax(-1) if self.categorical else h

    def act(self, x: Tensor, local: Tensor) -> Tensor:
        m = len(self.members)
        n = x.shape[0]
        if m == 1:
            return self.forward_padded(x[None])[0]
        order = torch.argsort(local, stable=True)
        ls = local[order]
        counts = torch.bincount(ls, minlength=m)
        e_max = int(counts.max())
        starts = torch.cumsum(counts, 0) - counts
        slot = ls * e_max + (torch.arange(n, device=x.device) - starts[ls])
        xp = x.new_zeros(m * e_max, x.shape[1])
        xp[slot] = x[order]
        y = self.forward_padded(xp.view(m, e_max, -1))
        y = y.reshape(m * e_max, *y.shape[2:])[slot]
        out = torch.empty_like(y)
        out[order] = y
        return out


def _elu(x: Tensor) -> Tensor:
    """ELU (alpha 1) as ``max(x, exp(min(x, 0)) − 1)`` (equal since e^x ≥ 1 + x; ~1e-8 from ``F.elu``):
    torch's CPU ELU kernel was ~30 % slower on these blocks, ~8 % of a whole stacked forward."""
    y = x.clamp_max(0).exp_().sub_(1.0)
    return torch.maximum(x, y, out=y)


def _stack_signature(policy: Any, d_in: int, adapter: str) -> tuple | None:
    """A hashable architecture key of a TrainedPolicy's actor, or ``None`` when it cannot be stacked."""
    from reciperl.nn.actor_critic import ActorCritic
    from reciperl.nn.distributions import Categorical, DiagGaussian

    model = getattr(policy, "model", None)
    if type(model) is not ActorCritic or not hasattr(model, "act_deterministic"):
        return None
    parts: list[Any] = []
    for mod in model.actor_trunk:
        if type(mod) is nn.Linear:
            if mod.bias is None:
                return None
            parts.append(("linear", mod.in_features, mod.out_features))
        elif type(mod) in _FUNCTIONAL:
            parts.append(repr(mod))
        else:
            return None  # an image encoder or another module: not stackable
    norm = model.obs_norm
    if norm is not None and d_in > norm.mean.shape[0]:
        return None
    idx = getattr(model, "actor_index", None)
    if idx is not None and int(idx.max()) >= d_in:
        return None
    if isinstance(model.dist, DiagGaussian):
        dist: tuple = ("gaussian", model.dist.dim)
    elif isinstance(model.dist, Categorical):
        dist = ("categorical", model.dist.n)
    else:
        return None
    head = model.actor_head
    return (d_in, adapter, None if norm is None else (float(norm.eps), float(norm.clip)),
            None if idx is None else tuple(int(i) for i in idx), tuple(parts), (head.in_features, head.out_features),
            dist, str(head.weight.device))


# ---------------------------------------------------------------------------------- the stack
class StackedPolicies:
    """The deterministic policies of one side's members, batched by architecture (module docstring).

    ``stack(obs, member, state=None)``: ``obs [E, D]`` the side's observations of ``E`` envs,
    ``member [E]`` (long) which member plays each env (``-1``: none; that env's action is zeros),
    ``state [E, 35]`` the env's global state (needed only where a member uses the ``state`` or
    ``egocentric+state`` adapter, see :attr:`needs_state`) -> actions ``[E, A]``.

    ``policies``: :class:`~reciperl.policies.TrainedPolicy` objects (stacked when they share an
    architecture) or any ``obs -> actions`` callables (scripted controllers; each its own group).
    ``side`` is the agent the policies play (``attacker`` / ``defender``; the egocentric adapter needs
    it) and ``env_observation`` what the env provides (``state`` or ``egocentric``).
    """

    def __init__(self, policies: Sequence[Any], side: str, env_observation: str = "state", action_dim: int = 4,
                 names: Sequence[str] | None = None, precision: str = "float32", device: str | torch.device = "cpu") -> None:
        if not policies:
            raise ValueError("StackedPolicies needs at least one policy")
        if env_observation not in ("state", "egocentric"):
            raise ValueError(f"env_observation must be 'state' or 'egocentric', not {env_observation!r}")
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, not {precision!r}")
        self.side, self.env_observation, self.action_dim = side, env_observation, int(action_dim)
        self.device = torch.device(device)
        self.names = list(names) if names is not None else [f"{side}#{k}" for k in range(len(policies))]
        self.adapters: list[str] = []
        buckets: dict[tuple, list[int]] = {}
        singles: list[int] = []
        for k, p in enumerate(policies):
            if not callable(p):
                raise ValueError(f"{self.names[k]}: a policy must be callable (obs -> actions), got {type(p).__name__}")
            dims = accepted_dims(p)
            ad = choose_adapter(dims, env_observation)
            if ad is None:
                have = " or ".join(map(str, dims))
                raise ValueError(f"{self.names[k]} takes {have}-value observations, but the env provides the "
                                 f"{STATE_DIM}-value state or the {EGO_DIM}-value egocentric view and no adapter makes {have}; "
                                 "give it a checkpoint trained on this task's observations")
            self.adapters.append(ad[0])
            sig = _stack_signature(p, ad[1], ad[0])
            if sig is None:
                singles.append(k)
            else:
                buckets.setdefault(sig, []).append(k)
        dtype = PRECISIONS[precision]
        self.groups: list[_Group] = []
        for sig, members in buckets.items():
            self.groups.append(_StackedMLP(members, [policies[k].model for k in members], sig[0], sig[1], dtype))
        for k in singles:
            self.groups.append(_Single(k, policies[k], self.adapters[k]))
        n = len(policies)
        group_of = torch.empty(n + 1, dtype=torch.long)
        local_of = torch.zeros(n + 1, dtype=torch.long)
        group_of[n] = -1  # member -1 (no policy) maps to index n
        for g, grp in enumerate(self.groups):
            for i, k in enumerate(grp.members):
                group_of[k], local_of[k] = g, i
        self._group_of, self._local_of = group_of.to(self.device), local_of.to(self.device)
        self._n = n
        self.needs_state = any(a in ("state", "egocentric+state") for a in self.adapters)

    def __len__(self) -> int:
        return self._n

    def __repr__(self) -> str:
        kinds = ", ".join(f"{len(g.members)} stacked" if isinstance(g, _StackedMLP) else "1 single" for g in self.groups)
        return f"StackedPolicies({self.side}: {self._n} policies in {len(self.groups)} groups: {kinds})"

    @torch.no_grad()
    def __call__(self, obs: Tensor, member: Tensor, state: Tensor | None = None) -> Tensor:
        e = obs.shape[0]
        m = torch.where(member < 0, self._n, member)
        gid = self._group_of[m]
        out: Tensor | None = None
        whole = len(self.groups) == 1 and bool((member >= 0).all())
        for g, grp in enumerate(self.groups):
            if whole:
                sel = None
                x, st, loc = obs, state, self._local_of[m]
            else:
                sel = (gid == g).nonzero().squeeze(1)
                if sel.numel() == 0:
                    continue
                x, st, loc = obs[sel], None if state is None else state[sel], self._local_of[m[sel]]
            a = grp.act(_adapt(grp.adapter, x.to(torch.float32), st, self.side, self.env_observation), loc)
            if out is None:
                out = torch.zeros((e, *a.shape[1:]), dtype=a.dtype, device=obs.device)
            if sel is None:
                out = a
            else:
                out[sel] = a.to(out.dtype)
        if out is None:
            out = torch.zeros(e, self.action_dim, dtype=torch.float32, device=obs.device)
        return out


__all__ = ["ADAPTERS", "PRECISIONS", "StackedPolicies", "accepted_dims", "choose_adapter"]
