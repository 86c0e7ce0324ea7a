"""A small-network backend: the rollout's actor forward and the update's minibatch step in NumPy.

On a CPU, the networks of classic-control PPO (e.g. two 32-32 tanh MLPs on 64-sample minibatches,
*Analysis of the Information Plane for Deep Reinforcement Learning Using Proximal Policy
Optimization*, Table II) cost almost nothing in arithmetic; the time goes to the per-operation
overhead of eager torch and of autograd's graph (several µs per op, some 60 ops per step). NumPy
calls cost about a microsecond each on arrays this small, so writing the forward pass and its
hand-derived backward pass here makes a minibatch's gradient several times cheaper.

With ``network.backend=numpy`` the rollout's per-step actor forward (:meth:`NumpyStep.rollout_sampler`:
the same noise from the same generator) and the update's minibatch gradient move here, and the
update's global-norm clip and Adam step (:class:`NumpyClipAdam`, on views of torch's optimiser
state). The gradients are written into the learner's flat gradient buffers
(:class:`~reciperl.nn.flat.FlatParameters`, zero-copy NumPy views), and everything around them is the autograd path's own code: the callbacks' pre-clip gradients,
data-parallel averaging, the KL hooks, the learning-rate schedules, checkpoints, and every statistic
and callback moment. Results equal the autograd path's to float32 rounding
(``tests/learn/test_small_mlp.py``).

What it covers (anything else is refused in one line naming the setting, or left to autograd by
``network.backend=auto``): flat MLP actor and critic (separate trunks, activations tanh or relu, no
observation groups), a categorical or diagonal-Gaussian head (learned, fixed or annealed std), the
clipped surrogate (Schulman et al., *Proximal Policy Optimization Algorithms*, eq. 7) with an
optional entropy bonus, the ``mse`` or ``clipped`` value loss in the joint optimiser, on the CPU in
float32. Observation normalisation and advantage standardisation are applied by the model's and the
loop's own torch code first, so they are exactly the autograd path's.

The derivatives (per sample i, minibatch size B; r = exp(log π − log π_old)):

- clipped surrogate L = −mean(min(r A, clip(r, 1 ± ε) A)): dL/d log π_i = −r_i c_i / B, with
  c_i = A_i where the unclipped term is the smaller, A_i · [r_i in the clip range] where the clipped
  one is, and their mean on a tie (torch's ``min`` splits the gradient of a tie in half);
- categorical: d log π(a)/dz = onehot(a) − p; entropy H = −Σ p log p, dH/dz = −p (log p + H);
- Gaussian: with u = (a − μ) e^(−log σ), d log π/dμ = u e^(−log σ), d log π/d log σ = u² − 1,
  dH/d log σ = 1 (the clamp of log σ passes the gradient inside its bounds only);
- values: mse (v − R)² → 2 (v − R); clipped max((v − R)², (v_c − R)²) with
  v_c = v_old + clip(v − v_old, ±ε) → 2 (v − R) or 2 (v_c − R) · [|v − v_old| ≤ ε], halves on a tie;
- a linear layer y = x Wᵀ + b: dW = dyᵀ x, db = Σ dy, dx = dy W; tanh: dx = dy (1 − y²); relu:
  dx = dy [y > 0].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from reciperl.nn.distributions import Categorical, DiagGaussian

#: activation module -> its name in this backend
ACTIVATIONS: dict[type[nn.Module], str] = {nn.Tanh: "tanh", nn.ReLU: "relu"}
BACKENDS = ("autograd", "numpy", "auto")


def unsupported(model: Any, r: Any) -> str | None:
    """Why the NumPy backend cannot run this model and recipe (None: it can)."""
    from reciperl.nn.actor_critic import ActorCritic

    if not isinstance(model, ActorCritic):
        return f"the model is a {type(model).__name__}, not reciperl's MLP ActorCritic"
    if model.shared or model.critic_trunk is None:
        return "network.shared=true (a shared trunk); set network.shared=false"
    if model._select_actor or model._select_critic:
        return "network.actor_obs / critic_obs select observation groups; leave them empty"
    if not isinstance(model.dist, (Categorical, DiagGaussian)):
        return f"the action distribution is {type(model.dist).__name__}; it covers Categorical and DiagGaussian heads"
    for trunk in (model.actor_trunk, model.critic_trunk):
        for m in trunk:
            if type(m) is not nn.Linear and type(m) not in ACTIVATIONS:
                return f"the network has a {type(m).__name__} layer; it covers flat MLPs with tanh or relu (network.encoder=flat)"
    p = next(model.parameters())
    if p.device.type != "cpu" or p.dtype != torch.float32:
        return f"the model is {p.dtype} on {p.device}; it runs float32 on the CPU"
    if r.objective.kind != "clip":
        return f"objective.kind={r.objective.kind}; it covers the clipped surrogate (objective.kind=clip)"
    if r.trust_region.kind in ("natural", "trpo"):
        return f"trust_region.kind={r.trust_region.kind} takes full-batch steps; it covers the first-order loop"
    if r.value.optimizer != "joint":
        return "value.optimizer=separate; it covers the joint loss (value.optimizer=joint)"
    if r.value.loss not in ("mse", "clipped"):
        return f"value.loss={r.value.loss}; it covers mse and clipped"
    if r.code_level.bounds_loss_coef > 0 and isinstance(model.dist, DiagGaussian):
        return "code_level.bounds_loss_coef > 0; set it to 0"
    return None


def use_numpy(model: Any, r: Any) -> bool:
    """Whether the update runs the NumPy backend: ``network.backend`` numpy (refused in one line where it
    cannot run), auto (where it can), autograd (never)."""
    backend = r.network.backend
    if backend == "autograd":
        return False
    why = unsupported(model, r)
    if why is None:
        return True
    if backend == "numpy":
        raise ValueError(f"network.backend=numpy cannot run this recipe: {why} (or set network.backend=auto / autograd)")
    return False


@dataclass
class _Layer:
    w: np.ndarray  # [out, in], a view of the flat parameter buffer
    b: np.ndarray
    gw: np.ndarray  # views of the flat gradient buffer
    gb: np.ndarray
    act: str | None  # the activation after it (None: the head)


def _layers(trunk: nn.Sequential, head: nn.Linear) -> list[_Layer]:
    mods = list(trunk) + [head]
    out: list[_Layer] = []
    for i, m in enumerate(mods):
        if type(m) is not nn.Linear:
            continue
        nxt = mods[i + 1] if i + 1 < len(mods) else None
        act = ACTIVATIONS[type(nxt)] if nxt is not None and type(nxt) is not nn.Linear else None
        if m.weight.grad is None or m.bias is None or m.bias.grad is None:
            raise ValueError("network.backend=numpy needs the learner's flat gradient buffers and biased linear layers")
        out.append(_Layer(m.weight.detach().numpy(), m.bias.detach().numpy(), m.weight.grad.numpy(), m.bias.grad.numpy(), act))
    return out


def _forward(layers: list[_Layer], x: np.ndarray) -> list[np.ndarray]:
    """The inputs of every layer and the output: ``[x, h1, ..., out]`` (float32, as the weights)."""
    hs = [x if x.dtype == np.float32 else x.astype(np.float32)]
    for la in layers:
        y = hs[-1] @ la.w.T
        y += la.b
        if la.act == "tanh":
            np.tanh(y, out=y)
        elif la.act == "relu":
            np.maximum(y, 0.0, out=y)
        hs.append(y)
    return hs


def _output(layers: list[_Layer], x: np.ndarray) -> np.ndarray:
    """The network's output alone (the rollout's per-step forward)."""
    return _forward(layers, x)[-1]


def _backward(layers: list[_Layer], hs: list[np.ndarray], dy: np.ndarray) -> None:
    """Write dL/dW and dL/db of every layer into the gradient buffers (``dy`` = dL/d output)."""
    for k in range(len(layers) - 1, -1, -1):
        la = layers[k]
        np.matmul(dy.T, hs[k], out=la.gw)
        np.sum(dy, axis=0, out=la.gb)
        if k == 0:
            break
        dy = dy @ la.w
        below = layers[k - 1].act
        h = hs[k]
        if below == "tanh":
            dy *= 1.0 - h * h
        elif below == "relu":
            dy *= h > 0


class NumpyStep:
    """One minibatch's gradient in NumPy for one model (its buffers' views are taken once)."""

    def __init__(self, model: Any, r: Any) -> None:
        self.model, self.r = model, r
        self.actor = _layers(model.actor_trunk, model.actor_head)
        self.critic = _layers(model.critic_trunk, model.critic_head)
        self.gauss = isinstance(model.dist, DiagGaussian)
        self.learned_std = self.gauss and isinstance(model.log_std, nn.Parameter)
        if self.learned_std:
            self.g_log_std = model.log_std.grad.numpy()
        self._cache: dict[str, Any] = {}

    def rollout_sampler(self, generator: torch.Generator | None = None):  # noqa: ANN201 - a closure
        """:meth:`ActorCritic.rollout_sampler <reciperl.nn.actor_critic.ActorCritic.rollout_sampler>` with the
        actor's forward in NumPy: the same noise from the same generator (a Gaussian's std hoisted as there,
        the categorical's Gumbel-max sample on the NumPy logits)."""
        m, layers = self.model, self.actor
        if self.gauss:
            std = m.log_std.detach().clamp(m.log_std_min, m.log_std_max).exp()

            def sample(obs: Tensor) -> Tensor:
                mean = torch.from_numpy(_output(layers, m.normalize(obs).numpy()))
                return mean + std * torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)

            return sample
        dist = m.dist

        def sample_discrete(obs: Tensor) -> Tensor:
            return dist.sample(torch.from_numpy(_output(layers, m.normalize(obs).numpy())), generator)

        return sample_discrete

    def forward(self, obs: Tensor, actions: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(distribution parameters, value, log π(a))`` as tensors (views of this step's arrays); the
        activations stay cached for :meth:`backward`."""
        m = self.model
        with torch.no_grad():
            x = m.normalize(obs).numpy()
        ha = _forward(self.actor, x)
        hc = _forward(self.critic, x)
        out, v = ha[-1], hc[-1][:, 0]
        c: dict[str, Any] = {"ha": ha, "hc": hc, "v": v}
        if self.gauss:
            ls = np.clip(m.log_std.detach().numpy(), m.log_std_min, m.log_std_max)
            inv = np.exp(-ls)
            u = (actions.numpy() - out) * inv
            logp = (-0.5 * u * u - ls - _LOG_SQRT_2PI).sum(-1)
            params = np.concatenate([out, np.broadcast_to(ls, out.shape)], -1)
            c.update(u=u, inv=inv, ls=ls)
        else:
            z = out - out.max(-1, keepdims=True)
            lse = np.log(np.exp(z).sum(-1, keepdims=True))
            lp_all = z - lse
            a = actions.numpy().astype(np.int64)
            logp = np.take_along_axis(lp_all, a[:, None], -1)[:, 0]
            params = out
            c.update(lp_all=lp_all, a=a)
        c["logp"] = logp
        self._cache = c
        return torch.from_numpy(params), torch.from_numpy(v), torch.from_numpy(logp)

    def entropy(self) -> np.ndarray:
        c = self._cache
        if self.gauss:
            return np.full(c["logp"].shape, (c["ls"] + 0.5 + _LOG_SQRT_2PI).sum(), dtype=np.float32)
        lp = c["lp_all"]
        return -(np.exp(lp) * lp).sum(-1)

    def backward(self, adv: np.ndarray, logp_old: np.ndarray, values_old: np.ndarray, returns: np.ndarray,
                 want_entropy_grad: bool) -> tuple[float, float | None, float, float]:
        """Write the gradient of the joint loss into the flat buffers; returns ``(pg, value loss, entropy, clipfrac)``."""
        r, c = self.r, self._cache
        code, eps = r.code_level, r.objective.clip_eps
        B = adv.shape[0]
        ratio = np.exp(c["logp"] - logp_old)
        unclipped = ratio * adv
        inside = (ratio >= 1.0 - eps) & (ratio <= 1.0 + eps)
        clipped = np.clip(ratio, 1.0 - eps, 1.0 + eps) * adv
        pg = -float(np.minimum(unclipped, clipped).mean())
        clipfrac = float((np.abs(ratio - 1.0) > eps).mean())
        coef = np.where(unclipped < clipped, adv, np.where(unclipped > clipped, adv * inside, 0.5 * adv * (1.0 + inside)))
        dlogp = (-ratio * coef / B).astype(np.float32)  # dL/d log π(a_i)
        ent = self.entropy()
        entropy = float(ent.mean())
        ec = code.entropy_coef if want_entropy_grad else 0.0
        if self.gauss:
            u, inv = c["u"], c["inv"]
            dout = dlogp[:, None] * u * inv  # d/dμ
            if self.learned_std:
                m = self.model
                g = (dlogp[:, None] * (u * u - 1.0)).sum(0) - ec  # −ec · mean(dH/d log σ) = −ec
                raw = m.log_std.detach().numpy()
                g = g * ((raw >= m.log_std_min) & (raw <= m.log_std_max))
                self.g_log_std[...] = g
        else:
            p = np.exp(c["lp_all"])
            dout = -p * dlogp[:, None]
            _add_onehot(dout, c["a"], dlogp)
            if ec:
                dout += (ec / B) * p * (c["lp_all"] + ent[:, None])  # −ec · dH/dz / B
        _backward(self.actor, c["ha"], dout.astype(np.float32, copy=False))
        # the value loss (joint): coef · [½] · mse or clipped
        v = c["v"]
        half = 0.5 if r.value.half else 1.0
        d = v - returns
        if r.value.loss == "mse":
            vl = float((d * d).mean()) * half
            dv = 2.0 * d
        else:
            ve = r.value.clip_eps
            delta = v - values_old
            dc = values_old + np.clip(delta, -ve, ve) - returns
            a2, b2 = d * d, dc * dc
            vl = float(np.maximum(a2, b2).mean()) * half
            passes = (delta >= -ve) & (delta <= ve)
            dv = np.where(a2 > b2, 2.0 * d, np.where(a2 < b2, 2.0 * dc * passes, d + dc * passes))
        dv = (dv * (r.value.coef * half / B)).astype(np.float32)[:, None]
        _backward(self.critic, c["hc"], dv)
        return pg, vl, entropy, clipfrac


class NumpyClipAdam:
    """The global-norm gradient clip and ``torch.optim.Adam``'s step, in NumPy on views of the optimiser's
    own parameters and state (so checkpoints, learning-rate schedules and resumes see torch's optimiser).

    The formulas are torch's: ``clip_grad_norm_`` scales every gradient by min(1, max / (‖g‖ + 1e-6));
    Adam (Kingma and Ba, *Adam: A Method for Stochastic Optimization*, Algorithm 1, with torch's
    ε outside the bias-corrected square root): m ← m + (1 − β1)(g − m), v ← β2 v + (1 − β2) g²,
    p ← p − lr / (1 − β1^t) · m / (√v / √(1 − β2^t) + ε). The first step (no state yet) is torch's own.
    """

    def __init__(self, optimizer: torch.optim.Optimizer, params: list[Tensor]) -> None:
        self.optimizer, self.params = optimizer, params

    @staticmethod
    def supported(optimizer: Any, scope: str) -> bool:
        if type(optimizer) is not torch.optim.Adam or scope != "global":
            return False
        return all(not g.get("amsgrad") and not g.get("weight_decay") and not g.get("maximize")
                   and not isinstance(g.get("lr"), Tensor) for g in optimizer.param_groups)

    def clip(self, max_norm: float) -> float:
        """Clip the gradients of ``params`` together in place; returns their pre-clip norm."""
        gs = [p.grad.numpy() for p in self.params]
        total = math.sqrt(sum(float(np.dot(g, g)) for g in gs))
        if max_norm > 0:
            coef = min(max_norm / (total + 1e-6), 1.0)
            for g in gs:
                g *= np.float32(coef)
        return total

    def step(self) -> None:
        opt = self.optimizer
        if any(not opt.state.get(p) for g in opt.param_groups for p in g["params"]):
            opt.step()  # the first step creates the state
            return
        for group in opt.param_groups:
            lr, (b1, b2), eps = group["lr"], group["betas"], group["eps"]
            for p in group["params"]:
                st = opt.state[p]
                t = st["step"].numpy()
                t += 1
                n = float(t)
                g, m, v, w = p.grad.numpy(), st["exp_avg"].numpy(), st["exp_avg_sq"].numpy(), p.detach().numpy()
                m += np.float32(1.0 - b1) * (g - m)
                v *= np.float32(b2)
                v += np.float32(1.0 - b2) * g * g
                denom = np.sqrt(v)
                denom /= np.float32(math.sqrt(1.0 - b2 ** n))
                denom += np.float32(eps)
                w -= np.float32(lr / (1.0 - b1 ** n)) * m / denom


def _add_onehot(dout: np.ndarray, a: np.ndarray, x: np.ndarray) -> None:
    dout[np.arange(dout.shape[0]), a] += x


_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)

__all__ = ["BACKENDS", "NumpyClipAdam", "NumpyStep", "unsupported", "use_numpy"]
