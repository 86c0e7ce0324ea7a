"""Contiguous parameter and gradient storage for a group of parameters.

RL networks are many small tensors; gradient clipping and Adam then pay one kernel launch (and a
Python-level dispatch) per tensor, which on a CPU costs more than the arithmetic. Here each
parameter of the group becomes a view into one flat buffer, and each gradient a view into one flat
gradient buffer that ``backward`` accumulates into in place. The optimiser and the gradient clip
then see a single tensor (``FlatParameters.param``) whose update the module's views share.
Mathematically nothing changes: Adam and norm clipping are elementwise / global operations.

**Gradients are never set to None.** torch's ``module.zero_grad()`` (``set_to_none=True``) would replace
each view by ``None``; the next ``backward`` then writes fresh gradient tensors that the flat buffer does
not see, and the optimiser steps on zeros (or stale values): training silently stops. So
:meth:`FlatParameters.zero_grad` zeroes in place and re-attaches any view (and ``param.grad``, which
``optimizer.zero_grad()`` sets to None) that was replaced, and the modules whose parameters are flat
views (:class:`~reciperl.nn.actor_critic.ActorCritic`) override ``zero_grad`` with :func:`zero_grad`,
which zeroes those gradients in place whatever ``set_to_none`` says.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.weak import WeakIdKeyDictionary

#: every parameter that is a FlatParameters view -> its gradient view into the flat gradient buffer
_GRAD_VIEWS: WeakIdKeyDictionary = WeakIdKeyDictionary()


class FlatParameters:
    """Re-homes ``params`` into one buffer; ``param`` is the tensor to hand to an optimiser."""

    def __init__(self, params: list[nn.Parameter]) -> None:
        params = [p for p in params if p.requires_grad]
        if not params:
            raise ValueError("FlatParameters needs at least one parameter that requires grad")
        dtype, device = params[0].dtype, params[0].device
        if any(p.dtype != dtype or p.device != device for p in params):
            raise ValueError("FlatParameters: all parameters must share one dtype and device")
        numel = sum(p.numel() for p in params)
        self.data = torch.empty(numel, dtype=dtype, device=device)
        self.grad = torch.zeros(numel, dtype=dtype, device=device)
        offset = 0
        with torch.no_grad():
            for p in params:
                n = p.numel()
                self.data[offset : offset + n].copy_(p.reshape(-1))
                p.data = self.data[offset : offset + n].view_as(p)
                # a defined grad makes autograd accumulate in place into the flat buffer
                p.grad = self.grad[offset : offset + n].view_as(p)
                _GRAD_VIEWS[p] = p.grad
                offset += n
        self.views = params
        self.grad_views = [p.grad for p in params]
        self.param = nn.Parameter(self.data)
        self.param.grad = self.grad

    def zero_grad(self) -> None:
        """Zero in place; never set grads to None (that would detach the views from the buffer).

        A view that something replaced (``model.zero_grad()`` of a module without :func:`zero_grad`,
        ``optimizer.zero_grad()`` on :attr:`param`) is re-attached here."""
        self.grad.zero_()
        if self.param.grad is not self.grad:
            self.param.grad = self.grad
        for p, g in zip(self.views, self.grad_views):
            if p.grad is not g:
                p.grad = g


def zero_grad(module: nn.Module, set_to_none: bool = True) -> None:
    """``module.zero_grad(set_to_none)``, except that gradients that are :class:`FlatParameters` views are
    zeroed in place (and re-attached if replaced): setting them to None would silently disconnect them
    from the flat buffer the optimiser steps. The other parameters' gradients are treated as torch does."""
    for p in module.parameters():
        view = _GRAD_VIEWS.get(p)
        if view is not None:
            if p.grad is not view:
                p.grad = view
            view.zero_()
        elif p.grad is not None:
            if set_to_none:
                p.grad = None
            else:
                if p.grad.grad_fn is not None:
                    p.grad.detach_()
                else:
                    p.grad.requires_grad_(False)
                p.grad.zero_()


__all__ = ["FlatParameters", "zero_grad"]
