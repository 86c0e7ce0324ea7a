"""The backward recursion ``y_t = x_t + c_t * y_{t+1}`` (``y_T = 0``) shared by the estimators."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def reverse_scan(x: Tensor, coef: Tensor) -> Tensor:
    """Discounted reverse cumulative sum with per-step coefficients, over the leading (time) axis.

    All environments advance together; only time is looped. On the CPU the loop runs on numpy
    views of the same memory: for a few environments its per-step cost is several times below that
    of torch's op dispatch, which matters for long single-env rollouts (T = 2048 in SB3's defaults).
    """
    T = x.shape[0]
    if x.device.type == "cpu" and not x.requires_grad:
        xn = x.detach().contiguous().numpy()
        cn = coef.detach().to(x.dtype).contiguous().numpy()
        out = np.empty_like(xn)
        run = np.zeros_like(xn[0])
        for t in range(T - 1, -1, -1):
            run = xn[t] + cn[t] * run
            out[t] = run
        return torch.from_numpy(out)
    out = torch.empty_like(x)
    run = torch.zeros_like(x[0])
    for t in range(T - 1, -1, -1):
        run = x[t] + coef[t] * run
        out[t] = run
    return out
