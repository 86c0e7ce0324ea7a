r"""Kraskov–Stögbauer–Grassberger (KSG) nearest-neighbour estimators of mutual information.

Kraskov, Stögbauer & Grassberger 2004, "Estimating mutual information", algorithm 1 (their eq. 8),
in the form of the NPEET library, which "Analysis of the Information Plane for Deep Reinforcement
Learning Using Proximal Policy Optimization" uses for its Information Plane:

.. math::
    I(X;Y) = \psi(k) + \psi(N) - \langle \psi(n_x) \rangle - \langle \psi(n_y) \rangle

where, for each sample i, ε_i is the max-norm (Chebyshev) distance to its k-th nearest neighbour in
the joint space (self excluded) and n_x(i), n_y(i) count the samples whose marginal distance to i is
*strictly* below ε_i, **self included** (KSG write ψ(n_x + 1) with self excluded; NPEET's
``avgdigamma`` counts self and uses ψ(n_x): the same number).

Implementation choices (each one guards against an artefact the paper above reports):

* **Own random numbers.** The 1e-10 tie-breaking noise (NPEET's ``add_noise``) and the shuffle-test
  permutations come from a :class:`torch.Generator` that belongs to the call: the caller's
  ``generator``, or, when None, a fresh generator seeded 0 *per call*. The global torch RNG is never
  touched, so measuring MI inside a training loop does not change the training run, and the same
  inputs always give the same estimate.
* **Strict radius.** n_x counts distances ``<= nextafter(ε, 0)`` (the largest double below ε), not
  ``< ε − 1e-15``: once ε is large (> 8, say unnormalised CartPole velocities) ε − 1e-15 rounds back
  to ε and the k-th neighbour itself is counted.
* **Raw values by default**, as NPEET (and so the paper above) computes: ``mi(x, y)`` is NPEET's
  ``mi(x, y)`` (k = 3, base 2, 1e-10·U[0, 1) noise on the raw values, max-norm). ``zscore=True``
  standardises each dimension first: the max-norm compares coordinates directly, so on the raw scale
  the variable of larger spread sets the joint ε, and CartPole-scale inputs (|s| ≤ 0.05) against a
  tanh layer spread over (−1, 1) give exactly 0 (n_y = N, n_x = k). Constant dimensions are left at 0,
  never divided by 0. The one deliberate difference from NPEET is the strict radius above.
* **Report, don't hide** (:class:`~reciperl.analysis.estimate.MIEstimate`): the saturation ceiling
  ψ(N) − ψ(k+1) that a deterministic relation y = f(x) reaches (4.18 bits at N = 64, k = 3), slightly
  negative values, discrete or constant inputs, and a shuffle-test null interval. The estimator's
  bias also grows with the dimension of x and y; compare estimates at equal N, k and dimension only.

Backends: a brute-force torch path (all-pairs Chebyshev distances in row chunks, so memory stays at
O(chunk·N)), and for large N a :class:`scipy.spatial.cKDTree` path (``query`` for ε,
``query_ball_point(r=array, p=inf, return_length=True)`` for the counts). scipy is optional.
:class:`BatchKSG` (and :func:`mi_pairs`, built on it) is the batched numpy path for many pairs on one
small minibatch (the Information Plane after every optimiser step).
"""

from __future__ import annotations

import functools
import itertools
import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from reciperl.analysis.estimate import (
    DegenerateInputWarning,
    MIEstimate,
    finish_flags,
    to_base,
)

F64 = torch.float64
INF = float("inf")

Method = Literal["auto", "torch", "kdtree"]

#: "auto" uses scipy's k-d tree above this many samples, for a joint dimension up to KDTREE_MAX_DIM.
#: Measured (1 thread, N=2000): 1-D vs 1-D 8 ms tree vs 160 ms brute force; 4-D vs 4-D a tie
#: (116 vs 119 ms); 4-D vs 32-D 740 vs 440 ms; 32-D vs 32-D 2260 vs 700 ms. Trees lose in high dimension.
KDTREE_MIN_N = 1000
KDTREE_MAX_DIM = 8
#: the torch path processes rows in chunks of at most this many distance-matrix entries per variable
#: (2**22 float64 = 32 MiB), so N = 20000 never materialises an N×N matrix
CHUNK_ELEMS = 2**22
#: a variable with at most this many distinct rows (and at most N/2) is treated as discrete
DISCRETE_MAX_VALUES = 10


# ----------------------------------------------------------------------------------------- helpers
def psi(n: float) -> float:
    """Digamma ψ(n) of a scalar (torch's, so scipy stays optional)."""
    return float(torch.special.digamma(torch.tensor(float(n), dtype=F64)))


def _psi_table(n: int, device: torch.device | str = "cpu") -> Tensor:
    # Counts are integers in [1, N]: ψ by table lookup is cheaper than digamma on every count.
    return torch.special.digamma(torch.arange(n + 1, dtype=F64, device=device))


def own_generator(generator: torch.Generator | None) -> torch.Generator:
    """The caller's generator, or a fresh CPU generator seeded 0 (a new one per call: deterministic)."""
    if generator is not None:
        return generator
    g = torch.Generator()
    g.manual_seed(0)
    return g


def as_2d(a: Any, name: str) -> Tensor:
    """numpy / torch / nested sequence → a detached float64 ``(N, d)`` tensor; 1-D becomes a column."""
    t = a.detach() if isinstance(a, Tensor) else torch.as_tensor(np.asarray(a))
    t = t.to(F64)
    if t.dim() == 1:
        t = t[:, None]
    elif t.dim() != 2:
        t = t.reshape(t.shape[0], -1)  # e.g. images (N, C, H, W): one sample per row
    if t.shape[0] == 0:
        raise ValueError(f"{name} has no samples")
    return t  # finiteness is checked once, on all variables together, by prepare_many


def uniform_noise(shape: torch.Size | tuple[int, ...], scale: float, generator: torch.Generator,
                  device: torch.device) -> Tensor:
    """``scale · U[0, 1)`` from ``generator`` only (never the global RNG), placed on ``device``."""
    u = torch.rand(shape, generator=generator, dtype=F64, device=generator.device)
    return (scale * u).to(device)


def prepare_many(arrays: Sequence[Tensor], names: Sequence[str], *, zscore: bool, noise: float,
                 generator: torch.Generator, warn: bool, discrete_check: bool = True,
                 stacklevel: int = 3) -> tuple[list[Tensor], list[list[str]]]:
    """Flag degenerate input, z-score each dimension, add the tie-breaking noise; for all variables at once.

    Order matters: the discreteness check looks at the raw values; the noise is added after z-scoring,
    so that it is 1e-10 *standard deviations* whatever the variable's scale (NPEET adds it to raw
    data, where 1e-10 is meaningless for data of scale 1e-12 and a no-op for scale 1e6). The noise of
    each variable is a consecutive ``(N, d)`` block of the generator's stream, in the given order, and
    is drawn even for a constant variable, so the stream does not depend on the data. The variables are concatenated column-wise so that every
    reduction runs once (this is the hot path of :func:`mi_pairs`); column statistics do not depend
    on the neighbouring columns.

    Returns the prepared ``(N, d_j)`` tensors and, per variable, its flags ("constant_<name>",
    "discrete_<name>").
    """
    n = arrays[0].shape[0]
    z = arrays[0] if len(arrays) == 1 else torch.cat(list(arrays), dim=1)
    if not bool(torch.isfinite(z).all()):
        bad = [name for a, name in zip(arrays, names) if not bool(torch.isfinite(a).all())]
        raise ValueError(f"NaN or infinite values in {bad}")
    bounds = [0]
    for a in arrays:
        bounds.append(bounds[-1] + a.shape[1])
    spans = list(itertools.pairwise(bounds))
    const_cols = z.amax(0) == z.amin(0)
    const_list = const_cols.tolist()
    flags: list[list[str]] = [[] for _ in arrays]
    if discrete_check:
        # Cheap screen first: a variable with <= 10 distinct rows has <= 10 distinct values in its
        # first column; only then pay for unique rows (torch.unique(dim=0) is slow on small batches).
        first = z[:, bounds[:-1]].sort(0).values
        distinct_first = (1 + (first[1:] != first[:-1]).sum(0)).tolist() if n > 1 else [1] * len(arrays)
    for j, ((lo, hi), name) in enumerate(zip(spans, names)):
        if all(const_list[lo:hi]):
            flags[j].append(f"constant_{name}")
        elif discrete_check and distinct_first[j] <= DISCRETE_MAX_VALUES:
            n_unique = distinct_first[j] if hi - lo == 1 else int(torch.unique(arrays[j], dim=0).shape[0])
            if n_unique <= DISCRETE_MAX_VALUES and n_unique <= n // 2:
                flags[j].append(f"discrete_{name}")
                if warn:
                    warnings.warn(
                        f"{name} looks discrete ({n_unique} distinct rows in N={n}): KSG assumes "
                        "continuous variables, and with a label the joint neighbourhoods are set by the "
                        "other variable's scale (often giving ~0); use reciperl.analysis.mi_mixed for a "
                        "continuous-vs-discrete pair", DegenerateInputWarning, stacklevel=stacklevel)
    if zscore:
        std = z.std(0, correction=0)
        # Constant columns: no division by 0; set them to exactly 0 (the mean can differ from the
        # value by an ulp, which would otherwise leave ±1e-17 "structure" for the noise to compete with).
        std = torch.where(const_cols, torch.ones_like(std), std)
        z = ((z - z.mean(0)) / std).masked_fill(const_cols, 0.0)
    if noise:
        # One draw of N·D numbers; variable j takes the consecutive block [N·lo_j, N·hi_j) as (N, d_j),
        # which is where its noise lies in the stream whatever else is drawn (one call: 2× cheaper).
        u = uniform_noise((n * bounds[-1],), noise, generator, z.device)
        blocks = [u[n * lo:n * hi].view(n, hi - lo) for lo, hi in spans]
        z = z + (blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=1))
    return [z[:, lo:hi] for lo, hi in spans], flags


def prepare(a: Tensor, name: str, *, zscore: bool, noise: float, generator: torch.Generator,
            warn: bool, discrete_check: bool = True, stacklevel: int = 4) -> tuple[Tensor, list[str]]:
    """:func:`prepare_many` for one variable."""
    out, flags = prepare_many([a], [name], zscore=zscore, noise=noise, generator=generator, warn=warn,
                              discrete_check=discrete_check, stacklevel=stacklevel)
    return out[0], flags[0]


def _check(k: int, *arrays: Tensor) -> int:
    n = arrays[0].shape[0]
    for t in arrays[1:]:
        if t.shape[0] != n:
            raise ValueError(f"all variables need the same number of samples, got {[a.shape[0] for a in arrays]}")
    if k < 1 or k >= n:
        raise ValueError(f"k must satisfy 1 <= k < N, got k={k}, N={n}")
    return n


def _scipy_ckdtree() -> Any:
    try:
        from scipy.spatial import cKDTree
    except ImportError as e:  # scipy is an optional dependency
        raise ImportError("method='kdtree' needs scipy, which reciperl does not install: pip install scipy") from e
    return cKDTree


def _pick_method(method: str, n: int, dim: int) -> str:
    if method not in ("auto", "torch", "kdtree"):
        raise ValueError(f"method must be 'auto', 'torch' or 'kdtree', got {method!r}")
    if method == "auto":
        if n <= KDTREE_MIN_N or dim > KDTREE_MAX_DIM:
            return "torch"
        try:
            _scipy_ckdtree()
        except ImportError:
            return "torch"
        return "kdtree"
    if method == "kdtree":
        _scipy_ckdtree()  # fail early with the install hint
    return method


# --------------------------------------------------------------------------- neighbour counting
def kth_smallest(d: Tensor, m: int) -> Tensor:
    """The m-th smallest value along the last dimension, ties counted (``kthvalue(m).values``).

    ``topk(m, largest=False)`` gives the same number and is 1.2× (N=64) to 4× (N=2000) faster than
    ``kthvalue`` on CPU.
    """
    return d.topk(m, dim=-1, largest=False, sorted=True).values[..., -1]


def knn_counts(parts: Sequence[Tensor], groups: Sequence[Sequence[int]], k: int, method: str,
               chunk_elems: int = CHUNK_ELEMS) -> tuple[Tensor, list[Tensor]]:
    """ε_i and the strict-radius counts of KSG for several marginal subspaces.

    ``parts`` are the variables (each ``(N, d_j)``); the joint space is their concatenation under the
    max-norm, so its distance is the max of the parts' distances. ε_i is the distance to the k-th
    neighbour, self excluded (NPEET: query k+1, take the last). For each group (a tuple of part
    indices) the count is #{j : max_{p in group} |z_p(i) − z_p(j)|_∞ ≤ nextafter(ε_i, 0)}, self included.
    Returns ``(eps, [counts per group])`` as CPU tensors of length N.
    """
    if method == "kdtree":
        return _knn_counts_kdtree(parts, groups, k)
    n = parts[0].shape[0]
    rows = max(1, chunk_elems // n)
    eps_chunks: list[Tensor] = []
    count_chunks: list[list[Tensor]] = [[] for _ in groups]
    for start in range(0, n, rows):
        stop = min(n, start + rows)
        dists = [torch.cdist(p[start:stop], p, p=INF) for p in parts]  # (R, N) each; self at 0 exactly
        joint = functools.reduce(torch.maximum, dists)
        eps = kth_smallest(joint, k + 1)  # k+1: the 0 of self is the 1st smallest
        radius = torch.nextafter(eps, torch.zeros_like(eps)).unsqueeze(-1)
        eps_chunks.append(eps.cpu())
        for gi, group in enumerate(groups):
            d = functools.reduce(torch.maximum, [dists[j] for j in group])
            count_chunks[gi].append((d <= radius).sum(-1).cpu())
    return torch.cat(eps_chunks), [torch.cat(c) for c in count_chunks]


def _knn_counts_kdtree(parts: Sequence[Tensor], groups: Sequence[Sequence[int]], k: int
                       ) -> tuple[Tensor, list[Tensor]]:
    ckdtree = _scipy_ckdtree()
    arrays = [p.cpu().numpy() for p in parts]
    joint = np.hstack(arrays)
    # k=[k+1] returns only the (k+1)-th distance (self is the first): ε_i, exactly as NPEET
    eps = ckdtree(joint).query(joint, k=[k + 1], p=np.inf)[0][:, 0]
    radius = np.nextafter(eps, 0)
    counts = []
    for group in groups:
        pts = np.hstack([arrays[j] for j in group])
        n = ckdtree(pts).query_ball_point(pts, r=radius, p=np.inf, return_length=True)
        counts.append(torch.as_tensor(np.asarray(n, dtype=np.int64)))
    return torch.as_tensor(eps), counts


def ksg_from_distances(dx: Tensor, dy: Tensor, k: int, psi_table: Tensor | None = None) -> Tensor:
    """KSG algorithm 1 in nats from batched marginal Chebyshev distance matrices ``(..., N, N)``.

    The joint max-norm distance is ``max(dx, dy)``; one top-k and two comparisons cover every
    matrix in the batch (the pairs of :func:`mi_pairs`, or the permutations of a shuffle test).
    """
    n = dx.shape[-1]
    table = _psi_table(n, dx.device) if psi_table is None else psi_table
    eps = kth_smallest(torch.maximum(dx, dy), k + 1)
    radius = torch.nextafter(eps, torch.zeros_like(eps)).unsqueeze(-1)
    nx = (dx <= radius).sum(-1)
    ny = (dy <= radius).sum(-1)
    return table[k] + table[n] - table.take(nx).mean(-1) - table.take(ny).mean(-1)


# ----------------------------------------------------------------------------------- estimators
def _mi_nats(x: Tensor, y: Tensor, k: int, method: str) -> float:
    n = x.shape[0]
    _, (nx, ny) = knn_counts([x, y], [(0,), (1,)], k, method)
    table = _psi_table(n)
    return float(table[k] + table[n] - table[nx].mean() - table[ny].mean())


def _null_nats(x: Tensor, y: Tensor, k: int, method: str, permutations: int,
               generator: torch.Generator) -> Tensor:
    """KSG estimates with y's rows permuted (the dependence destroyed, the marginals kept)."""
    n = x.shape[0]
    perms = [torch.randperm(n, generator=generator, device=generator.device).to(y.device)
             for _ in range(permutations)]
    if method == "torch" and n * n <= CHUNK_ELEMS:
        # Distances once; a permutation of y permutes rows and columns of its distance matrix.
        dx = torch.cdist(x, x, p=INF)
        dy = torch.cdist(y, y, p=INF)
        table = _psi_table(n, x.device)
        batch = max(1, CHUNK_ELEMS // (n * n))
        out = []
        for s in range(0, permutations, batch):
            p = torch.stack(perms[s:s + batch])  # (B, N)
            dyp = dy[p[:, :, None], p[:, None, :]]
            out.append(ksg_from_distances(dx.expand_as(dyp), dyp, k, table).cpu())
        return torch.cat(out)
    return torch.tensor([_mi_nats(x, y[p], k, method) for p in perms], dtype=F64)


def _interval(values_nats: Tensor, base: float, quantiles: tuple[float, float]) -> tuple[float, float]:
    q = torch.quantile(values_nats, torch.tensor(quantiles, dtype=F64))
    return to_base(float(q[0]), base), to_base(float(q[1]), base)


def mi(x: Any, y: Any, k: int = 3, base: float = 2, zscore: bool = False, noise: float = 1e-10,
       generator: torch.Generator | None = None, null: int = 0, estimate: bool = False, *,
       method: Method = "auto", null_quantiles: tuple[float, float] = (0.05, 0.95),
       warn: bool = True) -> float | MIEstimate:
    r"""Mutual information I(X;Y) by KSG algorithm 1 ("Estimating mutual information", Kraskov et al.).

    .. math:: I = [\psi(k) + \psi(N) - \langle\psi(n_x)\rangle - \langle\psi(n_y)\rangle] / \ln(\mathrm{base})

    Args:
        x, y: ``(N,)`` or ``(N, d)`` samples (numpy, torch or sequences); computed in float64.
        k: neighbours (KSG recommend 2–4; 3 as in NPEET).
        base: logarithm base of the result (2: bits).
        zscore: standardise every dimension first (off by default, as in NPEET; see the module doc
            for when to turn it on).
        noise: scale of the ``noise · U[0,1)`` added to each variable independently to break ties.
        generator: source of the noise and of the permutations; None → a fresh generator seeded 0 for
            this call. Draw order: x's noise, y's noise, then the permutations. The global RNG is never
            used.
        null: number of permutations of y for a shuffle test (0: none).
        estimate: return an :class:`MIEstimate` (always the case when ``null > 0``).
        method: "torch" (brute force in row chunks), "kdtree" (scipy's cKDTree; ImportError without
            scipy) or "auto" (kdtree for N > 1000 and a joint dimension ≤ 8 when scipy is
            importable, else torch; see ``KDTREE_MIN_N``).
        null_quantiles: quantiles of the permutation estimates that form ``MIEstimate.null``.
        warn: emit :class:`DegenerateInputWarning` for a discrete-looking variable.

    Returns:
        The estimate as a float, or an :class:`MIEstimate` with N, k, the ceiling ψ(N) − ψ(k+1), the
        null interval and flags ("constant_x/y" → value 0, "discrete_x/y", "saturated", "negative").
    """
    gen = own_generator(generator)
    xt, yt = as_2d(x, "x"), as_2d(y, "y")
    n = _check(k, xt, yt)
    (xt, yt), (fx, fy) = prepare_many([xt, yt], ["x", "y"], zscore=zscore, noise=noise, generator=gen,
                                      warn=warn)
    flags = fx + fy
    ceiling = to_base(psi(n) - psi(k + 1), base)
    interval: tuple[float, float] | None = None
    if any(f.startswith("constant_") for f in flags):
        value = 0.0  # I(X;Y) = 0 when either variable is constant; the estimator would give ψ-noise
        interval = (0.0, 0.0) if null > 0 else None
    else:
        m = _pick_method(method, n, xt.shape[1] + yt.shape[1])
        value = to_base(_mi_nats(xt, yt, k, m), base)
        if null > 0:
            interval = _interval(_null_nats(xt, yt, k, m, null, gen), base, null_quantiles)
    if not (estimate or null > 0):
        return value
    return MIEstimate(value=value, n=n, k=k, base=base, ceiling=ceiling, null=interval,
                      flags=finish_flags(value, ceiling, flags))


class BatchKSG:
    """KSG for a fixed list of pairs of a fixed set of variables, on one small batch at a time.

    The per-step engine of the Information Plane (X, h1, h2, Ŷ, Y of a 64-sample minibatch after every
    optimiser step) and the implementation of :func:`mi_pairs`. Each variable is prepared once
    (z-scored if asked, noised), its Chebyshev distance matrix is computed once, the joint distance of
    pair (a, b) is ``max(D_a, D_b)``, and all pairs go through one selection of the k-th neighbour
    and two comparisons. The numbers are KSG algorithm 1 exactly as :func:`mi` computes them (same
    noise layout as :func:`prepare_many`, the same strict radius): on 64 samples the cost is the
    per-call overhead of ~20 array operations, so the work runs in numpy on one ``(V, N, N)`` stack.

    Args:
        names: the variables to prepare, in noise-draw order (every name used by ``pairs``, plus any
            whose distances a caller needs for other estimators, e.g. the x side of a label pair).
        pairs: the KSG pairs (a, b), both in ``names``.
        k, base, zscore, noise: as :func:`mi` (defaults: NPEET's k = 3, bits, raw values, 1e-10).
    """

    def __init__(self, names: Sequence[str], pairs: Sequence[tuple[str, str]], k: int = 3, base: float = 2,
                 zscore: bool = False, noise: float = 1e-10) -> None:
        missing = {x for p in pairs for x in p} - set(names)
        if missing:
            raise KeyError(f"pairs name variables that are not given: {sorted(missing)}")
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.names, self.pairs = list(names), [tuple(p) for p in pairs]
        self.k, self.zscore, self.noise = k, zscore, noise
        self.log_base = math.log(base) if to_base(1.0, base) else 1.0  # to_base validates the base
        index = {name: i for i, name in enumerate(self.names)}
        self.ia = np.array([index[a] for a, _ in self.pairs], dtype=np.int64)
        self.ib = np.array([index[b] for _, b in self.pairs], dtype=np.int64)
        self._layouts: dict[tuple[int, ...], dict[str, Any]] = {}
        self._tables: dict[int, np.ndarray] = {}

    def table(self, n: int) -> np.ndarray:
        """ψ(0 … n) as a numpy array (cached per n)."""
        t = self._tables.get(n)
        if t is None:
            t = self._tables[n] = _psi_table(n).numpy()
        return t

    def _layout(self, n: int, dims: tuple[int, ...]) -> dict[str, Any]:
        key = (n, *dims)
        lay = self._layouts.get(key)
        if lay is None:
            bounds = np.concatenate([[0], np.cumsum(dims)]).astype(np.int64)
            spans = list(zip(bounds[:-1].tolist(), bounds[1:].tolist()))
            # prepare_many's noise layout: variable j takes the block [N·lo_j, N·hi_j) viewed as (N, d_j)
            gidx = np.concatenate([np.arange(n * lo, n * hi).reshape(n, hi - lo) for lo, hi in spans], 1)
            lay = self._layouts[key] = {"spans": spans, "starts": bounds[:-1], "gidx": gidx}
        return lay

    def columns(self, variables: Mapping[str, Any]) -> tuple[np.ndarray, tuple[int, ...]]:
        """The variables of one batch side by side, as a float64 ``(N, D)`` array in ``names`` order,
        and each variable's number of dimensions."""
        cols = [_as_np_2d(variables[name], name) for name in self.names]
        n = cols[0].shape[0]
        if any(c.shape[0] != n for c in cols):
            raise ValueError(f"all variables need the same number of samples, got {[c.shape[0] for c in cols]}")
        if not 1 <= self.k < n:
            raise ValueError(f"k must satisfy 1 <= k < N, got k={self.k}, N={n}")
        z = np.concatenate(cols, 1) if len(cols) > 1 else cols[0]
        if not np.isfinite(z).all():
            bad = [name for name, c in zip(self.names, cols) if not np.isfinite(c).all()]
            raise ValueError(f"NaN or infinite values in {bad}")
        return z, tuple(c.shape[1] for c in cols)

    def prepare(self, variables: Mapping[str, Any], generator: torch.Generator | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """The ``(V, N, N)`` Chebyshev distance matrices of the prepared variables (in ``names``
        order) and a ``(V,)`` bool of constant variables. Draws the noise from ``generator``
        (None → a fresh one seeded 0): one block of N·D numbers, whatever the data."""
        dist, constant = self.prepare_stack([variables], generator)
        return dist[0], constant[0]

    def prepare_stack(self, batches: Sequence[Mapping[str, Any]], generator: torch.Generator | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`prepare` for S batches of equal shapes at once: ``(S, V, N, N)`` distances and
        ``(S, V)`` constant flags, numerically what S calls of :meth:`prepare` give (the noise is
        drawn batch by batch, in order). One array operation covers all S batches, so the per-call
        overhead that dominates a 64-sample minibatch is paid once per stack.
        """
        gen = own_generator(generator)
        cols = [self.columns(b) for b in batches]
        shapes = {(z.shape[0], dims) for z, dims in cols}
        if len(shapes) != 1:
            raise ValueError(f"prepare_stack needs batches of equal shapes, got {sorted(shapes)}; prepare them one by one")
        z = np.stack([c for c, _ in cols])  # (S, N, D)
        s_, n, width = z.shape
        lay = self._layout(n, cols[0][1])
        const_cols = z.max(1) == z.min(1)  # (S, D)
        if self.zscore:  # as prepare_many: constant columns become exactly 0, never divided by 0
            std = z.std(1)
            std[const_cols] = 1.0
            z = (z - z.mean(1, keepdims=True)) / std[:, None, :]
            z = np.where(const_cols[:, None, :], 0.0, z)
        if self.noise:
            u = np.stack([torch.rand((n * width,), generator=gen, dtype=F64, device=gen.device).cpu().numpy()
                          for _ in range(s_)])
            z = z + self.noise * u[:, lay["gidx"]]
        # Each variable's Chebyshev matrix, exact (max and |a − b| do not round): torch.cdist for wide
        # variables (3–10× faster than numpy broadcasting over (N, N, d), and faster than one batched
        # call over variables zero-padded to the widest), a running max of per-column |a − b| for
        # narrow ones (X, logits, a label), where cdist's per-call overhead dominates.
        zt = torch.from_numpy(z)
        dist = np.empty((s_, len(lay["spans"]), n, n))
        for j, (lo, hi) in enumerate(lay["spans"]):
            out = dist[:, j]
            if hi - lo > NARROW_DIM:
                out[...] = torch.cdist(zt[..., lo:hi], zt[..., lo:hi], p=INF).numpy()
            else:
                np.abs(z[:, :, None, lo] - z[:, None, :, lo], out=out)
                for c in range(lo + 1, hi):
                    np.maximum(out, np.abs(z[:, :, None, c] - z[:, None, :, c]), out=out)
        constant = np.logical_and.reduceat(const_cols, lay["starts"], axis=1)
        return dist, constant

    def nats_from_distances(self, dist: np.ndarray, ia: np.ndarray | None = None, ib: np.ndarray | None = None
                            ) -> np.ndarray:
        """KSG algorithm 1 in nats for the pairs (``ia``, ``ib`` index the variable axis of ``dist``,
        ``(…, V, N, N)``; default: all pairs); returns ``(…, P)``."""
        ia = self.ia if ia is None else ia
        ib = self.ib if ib is None else ib
        k, n = self.k, dist.shape[-1]
        lead = dist.shape[:-3]
        d4 = dist.reshape((-1,) + dist.shape[-3:])  # (S, V, N, N)
        table = self.table(n)
        out = np.empty((d4.shape[0], len(ia)))
        step = max(1, BATCH_ELEMS // (n * n * d4.shape[0]))  # pairs per batch: memory stays O(batch · N²)
        for s0 in range(0, len(ia), step):
            da, db = d4[:, ia[s0:s0 + step]], d4[:, ib[s0:s0 + step]]
            joint = np.maximum(da, db)
            # the (k+1)-th smallest joint distance: self (exactly 0) is the first, as NPEET's query(k+1)
            eps = np.partition(joint, k, axis=-1)[..., k]
            radius = np.nextafter(eps, 0.0)[..., None]  # strictly closer than ε_i
            nx = np.count_nonzero(da <= radius, axis=-1)
            ny = np.count_nonzero(db <= radius, axis=-1)
            out[:, s0:s0 + step] = table[k] + table[n] - table[nx].mean(-1) - table[ny].mean(-1)
        return out.reshape(lead + (len(ia),))

    def estimate(self, dist: np.ndarray, constant: np.ndarray) -> np.ndarray:
        """Every pair's estimate in ``log(base)`` units (``(…, P)`` for ``(…, V, N, N)`` distances and
        ``(…, V)`` flags); 0 for a pair with a constant variable."""
        if not len(self.ia):
            return np.zeros(dist.shape[:-3] + (0,))
        nats = self.nats_from_distances(dist)
        return np.where(constant[..., self.ia] | constant[..., self.ib], 0.0, nats) / self.log_base

    def null(self, dist: np.ndarray, constant: np.ndarray, permutations: int, generator: torch.Generator,
             quantiles: tuple[float, float] = (0.05, 0.95)) -> np.ndarray:
        """Shuffle test: ``(P, 2)`` quantiles of the estimates with b's rows permuted (a permutation
        of b permutes rows and columns of its distance matrix); 0 for a constant pair."""
        n = dist.shape[-1]
        perms = torch.stack([torch.randperm(n, generator=generator, device=generator.device).cpu()
                             for _ in range(permutations)]).numpy()  # (R, N)
        table = torch.from_numpy(self.table(n))
        out = np.zeros((len(self.ia), 2))
        for p, (a, b) in enumerate(zip(self.ia, self.ib)):
            if constant[a] or constant[b]:
                continue
            dbp = torch.from_numpy(dist[b][perms[:, :, None], perms[:, None, :]])  # (R, N, N)
            da = torch.from_numpy(dist[a]).expand_as(dbp)
            nats = ksg_from_distances(da, dbp, self.k, table)
            out[p] = torch.quantile(nats, torch.tensor(quantiles, dtype=F64)).numpy() / self.log_base
        return out

    def __call__(self, variables: Mapping[str, Any], generator: torch.Generator | None = None) -> np.ndarray:
        """Every pair's estimate (``(P,)``, ``log(base)`` units) for one batch of the variables."""
        dist, constant = self.prepare(variables, generator)
        return self.estimate(dist, constant)


#: :class:`BatchKSG` computes the distances of a variable of at most this many dimensions column by
#: column in numpy, of a wider one by torch.cdist (measured at N = 64, 1 thread, CPU time: 1-d 5 vs
#: 17 µs, 2-d 17 vs 27 µs, 4-d a tie at 24 µs, 32-d 192 vs 78 µs)
NARROW_DIM = 2
#: float64 elements per batch of (N, N) matrices in :class:`BatchKSG` (64 MiB): every pair of a
#: 64-sample minibatch at once, one pair at a time for a 2048-sample probe
BATCH_ELEMS = 2**23


def _as_np_2d(a: Any, name: str) -> np.ndarray:
    """numpy / torch / sequence → a float64 ``(N, d)`` numpy array (1-D becomes a column)."""
    t = a.detach().cpu().numpy() if isinstance(a, Tensor) else np.asarray(a)
    t = t.astype(np.float64, copy=False)
    if t.ndim == 1:
        return t[:, None]
    if t.ndim == 0 or t.shape[0] == 0:
        raise ValueError(f"{name} has no samples")
    return t.reshape(t.shape[0], -1)


def mi_pairs(variables: Mapping[str, Any], pairs: Sequence[tuple[str, str]], k: int = 3,
             base: float = 2, zscore: bool = False, generator: torch.Generator | None = None, *,
             noise: float = 1e-10, warn: bool = True) -> dict[tuple[str, str], float]:
    """KSG estimates for many pairs of variables of one small batch, in one batched operation
    (:class:`BatchKSG`).

    Noise is drawn from ``generator`` (None → a fresh one seeded 0) for the variables that occur in
    ``pairs``, in the order of ``variables``; so ``mi_pairs({"x": x, "y": y}, [("x", "y")], g)`` and
    ``mi(x, y, generator=g')`` with ``g'`` in the same state use identical noise and give the same
    number. A pair with a constant variable gets 0. ``warn``: a :class:`DegenerateInputWarning` for a
    discrete-looking variable, as :func:`mi`. Returns ``{(a, b): value in log(base) units}``; use
    :func:`mi` with ``estimate=True`` on a pair for the ceiling, flags and a shuffle test.
    """
    used = {name for pair in pairs for name in pair}
    missing = used - set(variables)
    if missing:
        raise KeyError(f"pairs name variables that are not given: {sorted(missing)}")
    names = [name for name in variables if name in used]
    if not names:
        return {}
    if warn:  # the discreteness screen of prepare_many, on the raw values (no noise drawn)
        raw = [as_2d(variables[name], name) for name in names]
        prepare_many(raw, names, zscore=False, noise=0.0, generator=torch.Generator(), warn=True)
    values = BatchKSG(names, pairs, k=k, base=base, zscore=zscore, noise=noise)(variables, generator)
    return {tuple(p): float(v) for p, v in zip(pairs, values)}


def conditional_mi(x: Any, y: Any, z: Any, k: int = 3, base: float = 2, zscore: bool = False,
                   noise: float = 1e-10, generator: torch.Generator | None = None,
                   estimate: bool = False, *, method: Method = "auto",
                   warn: bool = True) -> float | MIEstimate:
    r"""Conditional mutual information I(X;Y|Z), Frenzel & Pompe 2007 ("Partial mutual information
    for coupling analysis of multivariate time series"), the conditional form of KSG as in NPEET:

    .. math:: I(X;Y|Z) = \psi(k) - \langle \psi(n_{xz}) + \psi(n_{yz}) - \psi(n_z) \rangle

    with ε_i from the joint (x, y, z) max-norm and every count strict and self-inclusive as in
    :func:`mi`. Noise order: x, y, z. No shuffle test: permuting y would also destroy its dependence
    on z (a valid null needs permutations local in z). The reported ceiling is :func:`mi`'s
    ψ(N) − ψ(k+1), a bound because I(X;Y|Z) ≤ I(X;(Y,Z)).
    """
    gen = own_generator(generator)
    xt, yt, zt = as_2d(x, "x"), as_2d(y, "y"), as_2d(z, "z")
    n = _check(k, xt, yt, zt)
    parts, per_var = prepare_many([xt, yt, zt], ["x", "y", "z"], zscore=zscore, noise=noise, generator=gen,
                                  warn=warn)
    flags = [f for fs in per_var for f in fs]
    ceiling = to_base(psi(n) - psi(k + 1), base)
    if "constant_x" in flags or "constant_y" in flags:
        value = 0.0
    else:
        m = _pick_method(method, n, sum(p.shape[1] for p in parts))
        _, (nxz, nyz, nz) = knn_counts(parts, [(0, 2), (1, 2), (2,)], k, m)
        table = _psi_table(n)
        value = to_base(float(table[k] - table[nxz].mean() - table[nyz].mean() + table[nz].mean()), base)
    if not estimate:
        return value
    return MIEstimate(value=value, n=n, k=k, base=base, ceiling=ceiling, null=None,
                      flags=finish_flags(value, ceiling, flags))


def entropy(x: Any, k: int = 3, base: float = 2, noise: float = 1e-10,
            generator: torch.Generator | None = None, *, method: Method = "auto") -> float:
    r"""Differential entropy by the Kozachenko–Leonenko estimator in the max-norm (as NPEET's ``entropy``).

    As written by Kraskov et al. in "Estimating mutual information" (section II), with the max-norm,
    whose unit ball has volume 2^d:

    .. math:: H(X) = \psi(N) - \psi(k) + d \,\langle \ln(2\varepsilon_i) \rangle

    ε_i the distance to the k-th neighbour (self excluded). No z-scoring: differential entropy depends
    on scale (Uniform[0, 2] has 1 bit, Uniform[0, 1] 0 bits). Noise as in :func:`mi`, on the raw scale.
    """
    gen = own_generator(generator)
    xt = as_2d(x, "x")
    n = _check(k, xt)
    xt, _ = prepare(xt, "x", zscore=False, noise=noise, generator=gen, warn=False, discrete_check=False)
    eps, _ = knn_counts([xt], [], k, _pick_method(method, n, xt.shape[1]))
    d = xt.shape[1]
    return to_base(psi(n) - psi(k) + d * float(torch.log(2 * eps).mean()), base)
