r"""Binning estimator of the Information Plane (Shwartz-Ziv & Tishby).

Shwartz-Ziv & Tishby 2017, "Opening the Black Box of Deep Neural Networks via Information": every
neuron's activation is discretised into bins (30 edges on [−1, 1] for tanh layers), a layer's state T
is the tuple of its neurons' bin indices, and entropies are plug-in entropies of these patterns:

.. math:: I(X;T) = H(T) - H(T \mid X), \qquad H(T \mid X) = \sum_x p(x) H(T \mid X = x)

For a deterministic network and distinct inputs H(T|X) = 0, so I(X;T) = H(T) ≤ log N: with N samples
the estimate can never exceed log2 N bits, and it reaches it as soon as every sample has its own
pattern. That is why every result reports the number of distinct patterns against N
(:class:`BinnedEstimate`): "compression" in such a plot can be nothing more than patterns merging
because activations saturate into the outer bins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from reciperl.analysis.estimate import to_base

F64 = torch.float64


@dataclass(frozen=True)
class BinnedEstimate:
    """A plug-in entropy or MI of binned patterns, with the counts that bound it."""

    value: float
    """The estimate in ``log(base)`` units (bits for base 2)."""
    n: int
    """Number of samples N."""
    patterns: int
    """Number of distinct patterns of T (the layer) among the N samples."""
    base: float
    """Logarithm base of ``value`` and ``ceiling``."""
    ceiling: float
    """log N in ``base``: the largest plug-in entropy N samples can show."""
    flags: tuple[str, ...] = ()
    """"saturated" (every sample its own pattern: value = log N), "single_pattern", "out_of_range"."""

    def __float__(self) -> float:
        return float(self.value)


def _as_2d(t: Any) -> Tensor:
    a = t.detach() if isinstance(t, Tensor) else torch.as_tensor(np.asarray(t))
    a = a.to(F64)
    return a[:, None] if a.dim() == 1 else a.reshape(a.shape[0], -1)


def _neuron_bins(t: Tensor, edges: Any, bins: int, low: float, high: float,
                 width: float | None) -> tuple[Tensor, bool]:
    """Per-neuron bin indices and whether any activation fell outside the edges."""
    if width is not None:
        if width <= 0:
            raise ValueError(f"width must be positive, got {width}")
        # Fixed width (unbounded activations, e.g. ReLU): bin j = [j·width, (j+1)·width), no range.
        return torch.floor(t / width).to(torch.int64), False
    e = torch.linspace(low, high, bins, dtype=F64) if edges is None else torch.as_tensor(edges, dtype=F64)
    e = e.to(t.device)
    if e.dim() != 1 or e.numel() < 2 or bool((e[1:] <= e[:-1]).any()):
        raise ValueError("edges must be a strictly increasing 1-D sequence of at least 2 values")
    # index i means e[i-1] <= t < e[i] (np.digitize's convention); 0 and len(e) are the outer bins
    idx = torch.bucketize(t, e, right=True)
    outside = bool(((t < e[0]) | (t > e[-1])).any())
    return idx, outside


def bin_layer(t: Any, edges: Any = None, bins: int = 30, low: float = -1.0, high: float = 1.0,
              width: float | None = None) -> Tensor:
    """Integer pattern ids, one per sample: equal ids ⇔ every neuron of the sample in the same bin.

    Args:
        t: ``(N,)`` or ``(N, neurons)`` activations.
        edges: explicit bin edges (overrides ``bins``, ``low``, ``high``).
        bins: number of *edges*, evenly spaced on [low, high] (the paper's ``linspace(-1, 1, 30)``
            for tanh layers: 29 interior bins, and values beyond the ends get outer bins).
        width: fixed bin width instead of edges (bins ``[j·w, (j+1)·w)``), for unbounded
            activations (e.g. 0.07).

    Returns:
        ``(N,)`` int64 ids in 0..P−1, P the number of distinct patterns.
    """
    a = _as_2d(t)
    idx, _ = _neuron_bins(a, edges, bins, low, high, width)
    return torch.unique(idx, dim=0, return_inverse=True)[1]


def _symbols(a: Any) -> Tensor:
    """Ids of exactly equal rows (an integer 1-D array is taken as ids already)."""
    t = a.detach() if isinstance(a, Tensor) else torch.as_tensor(np.asarray(a))
    if t.dim() == 1 and not t.is_floating_point():
        return torch.unique(t, return_inverse=True)[1]
    return torch.unique(_as_2d(t), dim=0, return_inverse=True)[1]


def _plugin_entropy_nats(ids: Tensor) -> float:
    p = torch.bincount(ids).to(F64)
    p = p[p > 0] / ids.numel()
    return float(-(p * p.log()).sum())


def _flags(patterns: int, n: int, outside: bool) -> tuple[str, ...]:
    flags = []
    if patterns == n and n > 1:
        flags.append("saturated")
    if patterns == 1:
        flags.append("single_pattern")
    if outside:
        flags.append("out_of_range")
    return tuple(flags)


def entropy_binned(t: Any, edges: Any = None, bins: int = 30, low: float = -1.0, high: float = 1.0,
                   width: float | None = None, base: float = 2) -> BinnedEstimate:
    """Plug-in entropy H(T) of the binned patterns of layer ``t`` (see :func:`bin_layer`).

    Flag "out_of_range": some activation lies beyond the edges (for a tanh layer impossible; for an
    unbounded layer a sign that ``width=`` should be used).
    """
    a = _as_2d(t)
    idx, outside = _neuron_bins(a, edges, bins, low, high, width)
    ids = torch.unique(idx, dim=0, return_inverse=True)[1]
    n, patterns = a.shape[0], int(ids.max()) + 1
    return BinnedEstimate(value=to_base(_plugin_entropy_nats(ids), base), n=n, patterns=patterns,
                          base=base, ceiling=to_base(math.log(n), base), flags=_flags(patterns, n, outside))


def mi_binned(x: Any, t: Any, edges: Any = None, bins: int = 30, low: float = -1.0, high: float = 1.0,
              width: float | None = None, base: float = 2) -> BinnedEstimate:
    """I(X;T) = H(T) − H(T|X) with T the binned patterns of layer ``t``.

    ``x`` is either integer ids (1-D integer array, e.g. labels Y for I(T;Y), or the output of
    :func:`bin_layer` for another layer) or an array whose exactly-equal rows are one symbol (raw
    inputs X, each distinct input its own symbol, as in the paper). With distinct inputs and a
    deterministic network H(T|X) = 0 and the result equals :func:`entropy_binned`'s H(T).
    """
    a = _as_2d(t)
    sx = _symbols(x).to(a.device)
    if sx.numel() != a.shape[0]:
        raise ValueError(f"x has {sx.numel()} samples but t has {a.shape[0]}")
    idx, outside = _neuron_bins(a, edges, bins, low, high, width)
    ids = torch.unique(idx, dim=0, return_inverse=True)[1]
    n, patterns = a.shape[0], int(ids.max()) + 1
    # H(T|X) = H(X,T) − H(X): joint symbols by pairing the two id sets
    joint = sx * patterns + ids
    h_t = _plugin_entropy_nats(ids)
    h_t_given_x = _plugin_entropy_nats(torch.unique(joint, return_inverse=True)[1]) - _plugin_entropy_nats(sx)
    return BinnedEstimate(value=to_base(h_t - h_t_given_x, base), n=n, patterns=patterns, base=base,
                          ceiling=to_base(math.log(n), base), flags=_flags(patterns, n, outside))


#: binning width for unbounded variables (logits, values): the bin width of 30 edges on [−1, 1]
UNBOUNDED_WIDTH = 2.0 / 29.0


def binned_pairs(variables: dict[str, Any], pairs: list[tuple[str, str]], bounded: set[str],
                 symbols: set[str] = frozenset({"X", "Y"}), base: float = 2) -> dict[str, Any]:
    """Binned plug-in MI for many pairs of one batch (the Information Plane recorder's ``"binning"``).

    Each variable is binned once: names in ``symbols`` (raw inputs X, labels Y) take each distinct
    row as its own symbol, names in ``bounded`` (tanh layers) 30 edges on [−1, 1], the rest (logits,
    values) a fixed width :data:`UNBOUNDED_WIDTH`. I(a;b) = H(a) + H(b) − H(a, b). Returns
    ``{"n", "null": {} (no shuffle test), "values": (P,) numpy in log(base) units, "patterns": {bounded
    name: distinct patterns}}``.
    """
    ids: dict[str, Tensor] = {}
    n = next(iter(variables.values())).shape[0]
    used = {x for p in pairs for x in p}
    for name, t in variables.items():
        if name not in used:
            continue
        if name in symbols:
            ids[name] = _symbols(t)
        elif name in bounded:
            ids[name] = bin_layer(t, bins=30, low=-1.0, high=1.0)
        else:
            ids[name] = bin_layer(t, width=UNBOUNDED_WIDTH)
    h = {name: _plugin_entropy_nats(i) for name, i in ids.items()}

    def joint(a: Tensor, b: Tensor) -> Tensor:
        return torch.unique(a * (int(b.max()) + 1) + b, return_inverse=True)[1]

    vals = [to_base(h[a] + h[b] - _plugin_entropy_nats(joint(ids[a], ids[b])), base) for a, b in pairs]
    return {"n": n, "null": {}, "values": np.array(vals), "patterns": {name: int(i.max()) + 1 for name, i in ids.items() if name in bounded}}
