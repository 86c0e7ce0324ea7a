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
- **Fixed assignments.** :meth:`StackedPolicies.assign` fixes which member plays each row for the
  calls that follow (the self-play runner's per-env opponent mixing: a new assignment on the steps
  where an env's episode ends, one call per env step): the sort is done once, and a stack that only some of its members play gathers
  those members' weights once and pads only their blocks.

- **Sync-free routing** (``sync_free=True``, the self-play runner's choice on CUDA). The sort above
  sizes its padded block by the largest member's share of the rows, a value the host must read from the
  device (a sync that stalls a GPU's queue at every assignment). Sync-free, every member of a stack
  acts on every row (``[M, E, D]``, one ``bmm`` per layer: M times the arithmetic, fixed shapes) and
  each row takes its member's output by a gather; a single group acts on every row and is kept where
  it plays (``torch.where``). ``assign`` then checks no member index (that check reads values too).

Observation adapters: every policy is given the observation layout it was trained on. On the combat
task (:mod:`reciperl.envs.drones.combat`) the env provides either the 35-value global state
(``observation=state``, the thesis "Autonomous Drone Control: A Reinforcement Learning Approach"
(Hansen), eq. 5) or the 21-value egocentric view; a policy that takes the other one is fed through an
adapter: ``egocentric`` (``egocentric_from_state`` of the side), ``state`` (the env's ``state()``), or
``egocentric+state`` (a 56-value input: the egocentric view with the global state appended). A policy
whose input none of these provides is refused in one line.

``obs_dim`` (instead of ``env_observation``) feeds every policy the observation as given, in any env
(the self-play runner: a side's own observation rows, MAPPO's appended ``state`` group included), and
``one_architecture=True`` refuses policies that do not all stack into one group (a population of one
recipe).

Outputs equal each policy's own ``act_deterministic`` on its envs up to float rounding (batched and
plain matmuls sum in different orders; ~1e-7). Each layer is ``bmm`` then ``add_`` of the bias, and ELU
(alpha 1) a faster formula (~1e-8 from ``F.elu``); ``legacy_numerics=True`` computes ``baddbmm`` and
``F.elu`` instead, the numerics of the self-play runner's former stack (``StackedActors``; they differ
in the last bits, e.g. for one row per member), so that the runner's per-env mixing reproduces runs of
earlier versions bit for bit. ``precision="bfloat16"`` runs the stacked layers in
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

from reciperl.nn.mlp import FUNCTIONAL_ACTIVATIONS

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


def adapt_input(kind: str, obs: Tensor, state: Tensor | None, side: str, env_observation: str) -> Tensor:
    """The input adapter ``kind`` (``choose_adapter``) applied: a policy's input from the env's observation and state."""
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
    """What a group of members provides: its members (global indices, local order), its adapter, ``act``
    (``plan`` precomputes what ``act`` needs for a fixed ``local``; ``act`` takes either)."""

    members: list[int]
    adapter: str

    def plan(self, local: Tensor) -> Any: ...

    def act(self, x: Tensor, local: Tensor | None, plan: Any = None) -> Tensor: ...  # x [n, D_in], local [n] -> [n, ...]

    def act_all(self, x: Tensor, local: Tensor) -> Tensor: ...  # every row, fixed shapes (sync-free routing)


class _Single(_Group):
    """One policy called on its own envs (a scripted controller, or any non-stackable policy)."""

    def __init__(self, member: int, policy: Callable[[Tensor], Tensor], adapter: str) -> None:
        self.members, self.policy, self.adapter = [member], policy, adapter

    def plan(self, local: Tensor) -> Any:
        return None

    def act(self, x: Tensor, local: Tensor | None, plan: Any = None) -> Tensor:
        return self.policy(x)

    def act_all(self, x: Tensor, local: Tensor) -> Tensor:
        """Every row's action as if this group played it (sync-free routing)."""
        return self.policy(x)


@dataclass(frozen=True)
class _Layer:
    weight: Tensor  # [M, in, out] (F.linear's weight, transposed)
    bias: Tensor  # [M, 1, out]
    act: Callable[[Tensor], Tensor] | None


@dataclass(frozen=True)
class _Plan:
    """A fixed assignment of rows to a stack's members: the sort, and the members that play."""

    order: Tensor  # [n] the rows sorted by member (stable)
    slot: Tensor  # [n] each sorted row's place in the padded [U * e_max] block
    e_max: int  # the most rows one member plays
    blocks: int  # U, the padded blocks (the members that play, or all members)
    used: Tensor | None  # [U] the members that play (their weights gathered), None: all members
    layers: list[_Layer] | None
    mean: Tensor | None
    std: Tensor | None


class _StackedMLP(_Group):
    """ActorCritic actors of one architecture: stacked parameters, one ``bmm`` per layer."""

    def __init__(self, members: list[int], models: list[nn.Module], d_in: int, adapter: str, dtype: torch.dtype,
                 legacy_numerics: bool = False) -> None:
        self.members, self.adapter, self.dtype, self.legacy = members, adapter, dtype, legacy_numerics
        m0 = models[0]
        dev = m0.actor_head.weight.device
        norms = [m.obs_norm for m in models]
        self.normalize = norms[0] is not None
        if self.normalize:
            self.mean = torch.stack([n.mean[:d_in].to(torch.float32) for n in norms])[:, None, :]  # [M, 1, D]
            self.std = torch.stack([n.std()[:d_in].to(torch.float32) for n in norms])[:, None, :]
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
                f = FUNCTIONAL_ACTIVATIONS[type(mod)]
                if type(mod) is nn.ELU:
                    f = _elu if mod.alpha == 1.0 and not legacy_numerics else partial(F.elu, alpha=mod.alpha)
                elif type(mod) is nn.LeakyReLU:
                    f = partial(F.leaky_relu, negative_slope=mod.negative_slope)
                layers[-1] = _Layer(layers[-1].weight, layers[-1].bias, f)
        heads = [m.actor_head for m in models]
        layers.append(_Layer(torch.stack([h.weight.detach().t() for h in heads]).to(dtype).contiguous(),
                             torch.stack([h.bias.detach() for h in heads])[:, None, :].to(dtype), None))
        self.layers = layers
        from reciperl.nn.distributions import Categorical

        self.categorical = isinstance(m0.dist, Categorical)

    def forward_padded(self, xp: Tensor, plan: _Plan | None = None) -> Tensor:
        """``[M, E, D_in]`` raw inputs -> ``[M, E, out]`` deterministic actions (mean, or argmax);
        ``[U, E, D_in]`` with a plan that gathered the ``U`` members that play."""
        layers, mean, std = self.layers, getattr(self, "mean", None), getattr(self, "std", None)
        if plan is not None and plan.used is not None:
            layers, mean, std = plan.layers, plan.mean, plan.std  # type: ignore[assignment]
        h = xp
        if self.normalize:
            h = (h - mean) / std
            if self.clip > 0:
                h = h.clamp(-self.clip, self.clip)
        if self.index is not None:
            h = h.index_select(-1, self.index)
        h = h.to(self.dtype)
        for layer in layers:
            if self.legacy:
                h = torch.baddbmm(layer.bias, h, layer.weight)
            else:
                h = torch.bmm(h, layer.weight).add_(layer.bias)  # (baddbmm first copies the broadcast bias: slower)
            if layer.act is not None:
                h = layer.act(h)
        h = h.to(torch.float32)
        return h.argmax(-1) if self.categorical else h

    def plan(self, local: Tensor, gather: bool = True) -> _Plan | None:
        """The sort of rows playing members ``local`` (``None``: one member, nothing to sort). ``gather``:
        when only some members play, their weights are gathered once and only their blocks padded."""
        m = len(self.members)
        if m == 1:
            return None
        used = None
        if gather:
            u, inv = torch.unique(local, return_inverse=True)
            if len(u) < m:
                used, local = u, inv
        blocks = m if used is None else len(used)
        order = torch.argsort(local, stable=True)
        ls = local[order]
        counts = torch.bincount(ls, minlength=blocks)
        e_max = int(counts.max()) if len(ls) else 0
        starts = torch.cumsum(counts, 0) - counts
        slot = ls * e_max + (torch.arange(len(ls), device=local.device) - starts[ls])
        if used is None:
            return _Plan(order, slot, e_max, blocks, None, None, None, None)
        layers = [_Layer(la.weight[used], la.bias[used], la.act) for la in self.layers]
        mean = self.mean[used] if self.normalize else None
        std = self.std[used] if self.normalize else None
        return _Plan(order, slot, e_max, blocks, used, layers, mean, std)

    def act_all(self, x: Tensor, local: Tensor) -> Tensor:
        """Every row ``e`` acted on by member ``local[e]`` with fixed shapes (sync-free routing): all members
        on all rows, then a gather."""
        m = len(self.members)
        y = self.forward_padded(x[None].expand(m, -1, -1))  # [M, E, out] (or [M, E])
        local = local.clamp(max=m - 1)  # rows of other groups hold their own groups' indices: any in range
        if y.dim() == 2:
            return y.gather(0, local[None])[0]
        return y.gather(0, local[None, :, None].expand(1, -1, y.shape[-1]))[0]

    def act(self, x: Tensor, local: Tensor | None, plan: _Plan | None = None) -> Tensor:
        if len(self.members) == 1:
            return self.forward_padded(x[None])[0]
        p = plan if plan is not None else self.plan(local, gather=False)  # type: ignore[arg-type]
        assert p is not None
        xp = x.new_zeros(p.blocks * p.e_max, x.shape[1])
        xp[p.slot] = x[p.order]
        y = self.forward_padded(xp.view(p.blocks, p.e_max, -1), p)
        y = y.reshape(p.blocks * p.e_max, *y.shape[2:])[p.slot]
        out = torch.empty_like(y)
        out[p.order] = y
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
        elif type(mod) in FUNCTIONAL_ACTIVATIONS:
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

    ``assign(member)`` fixes ``member`` for the calls that follow, ``stack(obs)`` (sorted once; see the
    module docstring).

    ``policies``: :class:`~reciperl.policies.TrainedPolicy` objects (stacked when they share an
    architecture) or any ``obs -> actions`` callables (scripted controllers; each its own group).
    ``side`` is the agent the policies play (``attacker`` / ``defender``; the egocentric adapter needs
    it) and ``env_observation`` what the env provides (``state`` or ``egocentric``). ``obs_dim``: feed
    every policy the observation as given (``obs_dim`` values, any env; ``env_observation`` is then
    unused); a policy that does not take ``obs_dim`` values is refused. ``one_architecture``: refuse
    trained policies that do not all stack into one group (scripted controllers stay groups of their own). ``legacy_numerics``: ``baddbmm`` and ``F.elu`` (the
    self-play runner's bit-exact numerics; module docstring). ``sync_free``: route rows with fixed shapes
    (every member on every row; module docstring), no value read on the host.
    """

    def __init__(self, policies: Sequence[Any], side: str, env_observation: str = "state", action_dim: int = 4,
                 names: Sequence[str] | None = None, precision: str = "float32", device: str | torch.device = "cpu",
                 obs_dim: int | None = None, one_architecture: bool = False, legacy_numerics: bool = False,
                 sync_free: bool = False) -> None:
        if not policies:
            raise ValueError("StackedPolicies needs at least one policy")
        if obs_dim is None and env_observation not in ("state", "egocentric"):
            raise ValueError(f"env_observation must be 'state' or 'egocentric', not {env_observation!r}")
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, not {precision!r}")
        self.side, self.env_observation, self.action_dim = side, env_observation, int(action_dim)
        self.sync_free = sync_free
        self.device = torch.device(device)
        self.names = list(names) if names is not None else [f"{side}#{k}" for k in range(len(policies))]
        self.adapters: list[str] = []
        buckets: dict[tuple, list[int]] = {}
        singles: list[int] = []
        for k, p in enumerate(policies):
            if not callable(p):
                raise ValueError(f"{self.names[k]}: a policy must be callable (obs -> actions), got {type(p).__name__}")
            dims = accepted_dims(p)
            if obs_dim is not None:
                if dims and obs_dim not in dims:
                    raise ValueError(f"{self.names[k]} takes {' or '.join(map(str, dims))}-value observations, "
                                     f"not the {obs_dim}-value observations given")
                ad: tuple[str, int] | None = ("obs", int(obs_dim))
            else:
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
        trained_singles = [k for k in singles if hasattr(policies[k], "model")]  # scripted controllers stay singles
        if one_architecture and trained_singles:
            k = trained_singles[0]
            raise ValueError(f"{self.names[k]} ({type(policies[k]).__name__}) cannot be stacked: only MLP actor-critics "
                             "(network.encoder=flat, a Gaussian or categorical head) stack")
        if one_architecture and len(buckets) > 1:
            raise ValueError("the policies have different architectures (layer sizes, activations, observation groups, "
                             "normaliser settings, heads); stack only policies of one recipe")
        dtype = PRECISIONS[precision]
        self.groups: list[_Group] = []
        for sig, members in buckets.items():
            self.groups.append(_StackedMLP(members, [policies[k].model for k in members], sig[0], sig[1], dtype, legacy_numerics))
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
        self._assigned: tuple[int, list[tuple[int, Tensor | None, Tensor, Any]]] | None = None

    def __len__(self) -> int:
        return self._n

    def __repr__(self) -> str:
        kinds = ", ".join(f"{len(g.members)} stacked" if isinstance(g, _StackedMLP) else "1 single" for g in self.groups)
        return f"StackedPolicies({self.side}: {self._n} policies in {len(self.groups)} groups: {kinds})"

    def _routes(self, member: Tensor) -> list[tuple[int, Tensor | None, Tensor]]:
        """``(group, its rows or None: all rows, their local member indices)`` of every group that plays."""
        m = torch.where(member < 0, self._n, member)
        if len(self.groups) == 1 and bool((member >= 0).all()):
            return [(0, None, self._local_of[m])]
        gid = self._group_of[m]
        routes = []
        for g in range(len(self.groups)):
            sel = (gid == g).nonzero().squeeze(1)
            if sel.numel():
                routes.append((g, sel, self._local_of[m[sel]]))
        return routes

    def _dense(self, member: Tensor) -> tuple[Tensor, Tensor]:
        """Each row's group (``-1``: none) and local member index, sync-free."""
        m = torch.where(member < 0, self._n, member)
        return self._group_of[m], self._local_of[m]

    def _call_dense(self, obs: Tensor, gid: Tensor, loc: Tensor, state: Tensor | None) -> Tensor:
        out: Tensor | None = None
        for g, grp in enumerate(self.groups):
            a = grp.act_all(adapt_input(grp.adapter, obs.to(torch.float32), state, self.side, self.env_observation), loc)
            if out is None:
                out = torch.zeros_like(a)
            here = gid == g
            out = torch.where(here.view(-1, *([1] * (a.dim() - 1))), a.to(out.dtype), out)
        assert out is not None
        return out

    def assign(self, member: Tensor) -> None:
        """Row ``i`` of the calls that follow without ``member`` is played by member ``member[i]`` (``-1``: none)."""
        member = member.to(self._group_of.device).long()
        if self.sync_free:
            self._assigned = (member.shape[0], self._dense(member))  # type: ignore[assignment]
            return
        if member.numel() and (int(member.min()) < -1 or int(member.max()) >= self._n):
            raise ValueError(f"StackedPolicies.assign: member indices must lie in [-1, {self._n})")
        self._assigned = (member.shape[0], [(g, sel, loc, self.groups[g].plan(loc)) for g, sel, loc in self._routes(member)])

    @torch.no_grad()
    def __call__(self, obs: Tensor, member: Tensor | None = None, state: Tensor | None = None) -> Tensor:
        e = obs.shape[0]
        if self.sync_free:
            if member is not None:
                gid, loc = self._dense(member.to(self._group_of.device).long())
            elif self._assigned is None:
                raise RuntimeError("StackedPolicies: pass member, or call assign(member) first")
            else:
                rows, (gid, loc) = self._assigned  # type: ignore[misc]
                if rows != e:
                    raise ValueError(f"StackedPolicies: {e} observation rows, but assign() was given {rows} members")
            return self._call_dense(obs, gid, loc, state)
        if member is not None:
            routes = [(g, sel, loc, None) for g, sel, loc in self._routes(member)]
        elif self._assigned is None:
            raise RuntimeError("StackedPolicies: pass member, or call assign(member) first")
        else:
            rows, routes = self._assigned
            if rows != e:
                raise ValueError(f"StackedPolicies: {e} observation rows, but assign() was given {rows} members")
        out: Tensor | None = None
        for g, sel, loc, plan in routes:
            grp = self.groups[g]
            x, st = (obs, state) if sel is None else (obs[sel], None if state is None else state[sel])
            a = grp.act(adapt_input(grp.adapter, x.to(torch.float32), st, self.side, self.env_observation), loc, plan)
            if sel is None:  # one group plays every row
                out = a
                continue
            if out is None:
                out = torch.zeros((e, *a.shape[1:]), dtype=a.dtype, device=obs.device)
            out[sel] = a.to(out.dtype)
        if out is None:
            out = torch.zeros(e, self.action_dim, dtype=torch.float32, device=obs.device)
        return out


__all__ = ["ADAPTERS", "PRECISIONS", "StackedPolicies", "accepted_dims", "adapt_input", "choose_adapter"]
