"""Contiguous parameter and gradient storage for a group of parameters.

RL networks are many small tensors; gradient clipping and Adam then pay one kernel launch (and a
Python-level dispatch) per tensor, which on a CPU costs more than the arithmetic. Here each
parameter of the group becomes a view into one flat buffer, and each gradient a view into one flat
gradient buffer that ``backward`` accumulates into in place. The optimiser and the gradient clip
then see a single tensor (``FlatParameters.param``) whose update the module's views share.
Mathematically nothing changes: Adam and norm clipping are elementwise / global operations.
"""

from __future__ import annotations

import torch
from torch import nn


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
                offset += n
        self.views = params
        self.param = nn.Parameter(self.data)
        self.param.grad = self.grad

    def zero_grad(self) -> None:
        """Zero in place; never set grads to None (that would detach the views from the buffer)."""
        self.grad.zero_()
