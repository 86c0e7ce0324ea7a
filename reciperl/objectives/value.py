"""Value-function losses: MSE, PPO-style clipped, Huber.

``returns`` and ``v_old`` are detached inside: they are regression targets / anchors, not functions
of the current parameters.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

#: Names of the value losses a recipe can pick.
VALUE_LOSSES: tuple[str, ...] = ("mse", "clipped", "huber")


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


def value_loss(kind: str, v: Tensor, v_old: Tensor | None, returns: Tensor, clip_eps: float,
               huber_delta: float, half: bool) -> Tensor:
    """Dispatch to the value loss named ``kind`` (one of :data:`VALUE_LOSSES`).

    Arguments a loss does not use are ignored (``v_old``/``clip_eps`` outside ``"clipped"``,
    ``huber_delta`` outside ``"huber"``, ``half`` for ``"huber"``, whose ½ is built in).

    Raises:
        ValueError: for an unknown ``kind``, or ``"clipped"`` without ``v_old``.
    """
    if kind == "mse":
        return mse_value_loss(v, returns, half)
    if kind == "clipped":
        if v_old is None:
            raise ValueError("value loss 'clipped' needs v_old (the values at rollout time)")
        return clipped_value_loss(v, v_old, returns, clip_eps, half)
    if kind == "huber":
        return huber_value_loss(v, returns, huber_delta)
    raise ValueError(f"unknown value loss {kind!r}; valid kinds: {', '.join(VALUE_LOSSES)}")
