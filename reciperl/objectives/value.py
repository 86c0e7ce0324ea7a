"""Value-function losses: MSE, PPO-style clipped, Huber.

``returns`` and ``v_old`` are detached inside: they are regression targets / anchors, not functions
of the current parameters. The value-loss registry :data:`VALUE_LOSS_FNS` maps ``value.loss`` to a
function of one :class:`ValueInputs`; :func:`register_value_loss` adds one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
import torch.nn.functional as F
from torch import Tensor


def _check_same_shape(**tensors: Tensor) -> None:
    """Raise ``ValueError`` on mismatched shapes: a ``[B, 1]`` critic output against ``[B]`` returns
    would broadcast to ``[B, B]`` and regress every value onto every return."""
    items = list(tensors.items())
    name0, t0 = items[0]
    for name, t in items[1:]:
        if t.shape != t0.shape:
            raise ValueError(f"{name} has shape {tuple(t.shape)} but {name0} has {tuple(t0.shape)}")


def mse_value_loss(v: Tensor, returns: Tensor, half: bool) -> Tensor:
    """Mean squared error ``mean((v − R)²)``, times 0.5 when ``half``.

    ``half`` exists for parity: CleanRL puts ½ inside the loss (then multiplies by vf_coef 0.5),
    SB3 does not; the factor only rescales the effective value learning rate.
    """
    _check_same_shape(v=v, returns=returns)
    loss = (v - returns.detach()).pow(2).mean()
    return 0.5 * loss if half else loss


def clipped_value_loss(v: Tensor, v_old: Tensor, returns: Tensor, clip_eps: float,
                       half: bool) -> Tensor:
    r"""PPO value clipping (OpenAI baselines ppo2; used by CleanRL, rsl_rl, skrl).

    .. math::
        \mathrm{mean}\big(\max((v-R)^2,\ (v_{old} + \mathrm{clip}(v - v_{old}, -\epsilon, \epsilon) - R)^2)\big)

    times 0.5 when ``half``. The max is pessimistic like the policy clip: once v has moved more than
    ε from ``v_old`` *towards* R, the clipped term dominates and the gradient is zero; moves away
    from R are never clipped. (Andrychowicz et al. 2021 found it does not help; offered for parity.)
    """
    _check_same_shape(v=v, v_old=v_old, returns=returns)
    returns = returns.detach()
    v_old = v_old.detach()
    v_clipped = v_old + torch.clamp(v - v_old, -clip_eps, clip_eps)
    loss = torch.max((v - returns).pow(2), (v_clipped - returns).pow(2)).mean()
    return 0.5 * loss if half else loss


def huber_value_loss(v: Tensor, returns: Tensor, delta: float) -> Tensor:
    r"""Huber loss (Huber 1964), mean over the batch.

    :math:`\tfrac12 x^2` for :math:`|x| \le \delta`, else :math:`\delta(|x| - \tfrac12\delta)`,
    with :math:`x = v - R`: quadratic near the target, linear for outliers so a few large returns do
    not dominate the gradient.
    """
    _check_same_shape(v=v, returns=returns)
    return F.huber_loss(v, returns.detach(), reduction="mean", delta=delta)


@dataclass(frozen=True)
class ValueInputs:
    """What one minibatch hands a value loss (``value.loss``); each loss reads only its own parameters."""

    v: Tensor  # the critic's prediction, with graph
    v_old: Tensor | None  # the values at rollout time (the clipping anchor); None where none exist
    returns: Tensor  # the regression targets (standardised under value normalisation)
    clip_eps: float  # value clipping range (loss=clipped)
    huber_delta: float  # Huber delta (loss=huber)
    half: bool  # multiply the squared error by 1/2 (CleanRL's convention)


#: A value loss: ``inputs -> scalar loss to minimise``.
ValueLoss = Callable[[ValueInputs], Tensor]


def _mse(x: ValueInputs) -> Tensor:
    return mse_value_loss(x.v, x.returns, x.half)


def _clipped(x: ValueInputs) -> Tensor:
    if x.v_old is None:
        raise ValueError("value loss 'clipped' needs v_old (the values at rollout time)")
    return clipped_value_loss(x.v, x.v_old, x.returns, x.clip_eps, x.half)


def _huber(x: ValueInputs) -> Tensor:
    return huber_value_loss(x.v, x.returns, x.huber_delta)


#: The value-loss registry: ``value.loss`` -> loss. A new value loss is its function, one
#: :func:`register_value_loss` call (or entry here) and its test; the recipe's choices read this dict.
VALUE_LOSS_FNS: dict[str, ValueLoss] = {
    "mse": _mse,
    "clipped": _clipped,
    "huber": _huber,
}

#: Names of the built-in value losses (the recipe reads :data:`VALUE_LOSS_FNS`, which registration extends).
VALUE_LOSSES: tuple[str, ...] = tuple(VALUE_LOSS_FNS)


def register_value_loss(name: str, fn: ValueLoss) -> None:
    """Make ``fn`` the value loss ``value.loss=name`` (the recipe accepts the name from now on).

    Raises:
        ValueError: if ``name`` is taken.
    """
    if name in VALUE_LOSS_FNS:
        raise ValueError(f"value loss {name!r} is already registered; pick another name or del VALUE_LOSS_FNS[{name!r}] first")
    VALUE_LOSS_FNS[name] = fn


def value_loss(kind: str, v: Tensor, v_old: Tensor | None, returns: Tensor, clip_eps: float,
               huber_delta: float, half: bool) -> Tensor:
    """Run the value loss registered as ``kind`` (a key of :data:`VALUE_LOSS_FNS`).

    Arguments a loss does not use are ignored (``v_old``/``clip_eps`` outside ``"clipped"``,
    ``huber_delta`` outside ``"huber"``, ``half`` for ``"huber"``, whose ½ is built in).

    Raises:
        ValueError: for an unknown ``kind``, or ``"clipped"`` without ``v_old``.
    """
    fn = VALUE_LOSS_FNS.get(kind)
    if fn is None:
        raise ValueError(f"unknown value loss {kind!r}; valid kinds: {', '.join(VALUE_LOSS_FNS)}")
    return fn(ValueInputs(v, v_old, returns, clip_eps, huber_delta, half))
