r"""Mutual information between a continuous variable and a discrete label, and discrete entropy.

Ross 2014, "Mutual information between discrete and continuous data sets":

.. math::
    I(X;L) = \psi(N) - \langle \psi(N_{l_i}) \rangle + \langle \psi(k_i) \rangle - \langle \psi(m_i) \rangle

For sample i with label l_i, d_i is the distance to its k-th nearest neighbour *among the samples
with the same label* (N_{l_i} of them); m_i is the number of samples of *any* label closer than d_i.

**Why plain KSG fails on a label.** KSG's joint max-norm distance is max(|Δx|, |Δy|). A binary label
y (z-scored: ±1) has marginal distances of only two sizes: ~1e-10 (the tie-breaking noise, same
class) and the label gap 2 (other class). Two regimes follow, and neither is a meaningful estimate:

* the k-th joint neighbour is nearer than the gap (low-dimensional, well-scaled x): the
  neighbourhood lies inside one class, n_y(i) is the whole class, and KSG turns into the formula
  above by accident of scale: change the units of y and the number changes;
* it is farther than the gap (x of high dimension, e.g. a 32-neuron layer, or x of large scale): the
  neighbourhood mixes both classes, ε_i is set by x alone, n_x(i) = k and n_y(i) = N, and the
  estimate is ψ(k) + ψ(N) − ψ(k) − ψ(N) = 0, whatever the dependence.

* it lies at the gap itself (a cross-class neighbour, ε_i = gap ± 1e-10): whether the other
  class's samples count is decided by the tie-breaking noise, so the estimate changes with the
  noise draw (for a 32-neuron tanh layer against a raw 0/1 label at N = 64, NPEET's own estimate
  spans 0.049 bits over five noise seeds, around a value of 0.09 bits).

Without the noise, the ties make the k-th neighbour ill-defined as well. The estimator here never
measures distances in label space: the label only selects the neighbour set.

:class:`BatchMixed` is the batched form for many pairs of one small batch (KSG for the continuous
pairs, this estimator for the label pairs, on shared distance matrices), and for all the minibatches
of an epoch at once: the Information Plane recorder's engine.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from reciperl.analysis.estimate import (
    DegenerateInputWarning,
    MIEstimate,
    finish_flags,
    to_base,
)
from reciperl.analysis.ksg import (
    CHUNK_ELEMS,
    F64,
    INF,
    BatchKSG,
    _interval,
    _psi_table,
    as_2d,
    own_generator,
    prepare,
)


def _label_ids(labels: Any) -> Tensor:
    """Integer ids 0..C−1 for the distinct labels (rows, for 2-D labels), compared exactly."""
    t = labels.detach() if isinstance(labels, Tensor) else torch.as_tensor(np.asarray(labels))
    if t.dim() > 1:
        t = t.reshape(t.shape[0], -1)
        return torch.unique(t, dim=0, return_inverse=True)[1].cpu()
    return torch.unique(t, return_inverse=True)[1].cpu()


def entropy_discrete(labels: Any, base: float = 2) -> float:
    """Plug-in (maximum-likelihood) entropy −Σ p log p of discrete labels (rows for 2-D input).

    Biased low for few samples per label (by about (C − 1)/(2N) nats, Miller–Madow); exact for the
    empirical distribution.
    """
    ids = _label_ids(labels)
    p = torch.bincount(ids).to(F64) / ids.numel()
    p = p[p > 0]
    return to_base(float(-(p * p.log()).sum()), base)


def _ross_nats(x: Tensor, ids: Tensor, k: int, chunk_elems: int = CHUNK_ELEMS,
               dist: Tensor | None = None) -> tuple[float, float]:
    """Ross's estimator (nats) and its ceiling ψ(N) − ⟨ψ(N_l)⟩ on samples whose label repeats.

    Matches scikit-learn's ``_compute_mi_cd``: k_i = min(k, N_{l_i} − 1) per label, the radius
    ``nextafter(d_i, 0)`` (strictly closer than the k-th same-label neighbour), m_i counted with
    self included, so m_i ≥ k_i and ψ(k_i) − ψ(m_i) ≤ 0 (hence the ceiling). Unlike scikit-learn the
    result is not clamped at 0 (a negative value is flagged instead) and x may be multi-dimensional
    (max-norm, as in KSG). ``dist``: the full ``(N, N)`` distance matrix, when the caller reuses it
    (the shuffle test permutes only the labels).
    """
    n = x.shape[0]
    counts = torch.bincount(ids)
    n_label = counts[ids]  # N_{l_i}
    k_i = torch.clamp(n_label - 1, max=k)
    kmax = int(k_i.max())
    dev = x.device
    ids_d, k_d = ids.to(dev), k_i.to(dev)
    rows = n if dist is not None else max(1, chunk_elems // n)
    m_chunks = []
    for start in range(0, n, rows):
        stop = min(n, start + rows)
        d = dist if dist is not None else torch.cdist(x[start:stop], x, p=INF)  # (R, N), self at 0
        same = ids_d[start:stop, None] == ids_d[None, :]
        # sorted kmax+1 smallest same-label distances; index k_i is the k_i-th neighbour (self is index 0)
        near = d.masked_fill(~same, INF).topk(kmax + 1, dim=-1, largest=False, sorted=True).values
        d_k = near.gather(1, k_d[start:stop, None])
        radius = torch.nextafter(d_k, torch.zeros_like(d_k))
        m_chunks.append((d <= radius).sum(-1).cpu())
    m = torch.cat(m_chunks)
    table = _psi_table(n)
    ceiling = _ceiling_nats(ids)
    value = ceiling + float(table[k_i].mean() - table[m].mean())
    return value, ceiling


def _ceiling_nats(ids: Tensor) -> float:
    """ψ(N) − ⟨ψ(N_l)⟩: the estimate when every neighbourhood holds only its own label (m_i = k_i)."""
    n = ids.numel()
    table = _psi_table(n)
    return float(table[n] - table[torch.bincount(ids)[ids]].mean())


def mi_mixed(x: Any, labels: Any, k: int = 3, base: float = 2, zscore: bool = True,
             noise: float = 1e-10, generator: torch.Generator | None = None, null: int = 0,
             estimate: bool = False, *, null_quantiles: tuple[float, float] = (0.05, 0.95),
             warn: bool = True) -> float | MIEstimate:
    """I(X; label) for continuous x and a discrete label, Ross 2014 (see the module doc).

    Args:
        x: ``(N,)`` or ``(N, d)`` continuous samples; z-scored per dimension and noised as in
            :func:`reciperl.analysis.mi` (noise from ``generator``, None → fresh generator seeded 0).
        labels: ``(N,)`` discrete labels (any dtype, compared exactly; rows of a 2-D array are labels).
        k: neighbours within a label (clipped to N_l − 1 for small labels, flag "k_clipped").
        null: permutations of the labels for a shuffle test (drawn after x's noise).

    Samples whose label occurs once are dropped (flag "dropped_singletons"), as in scikit-learn: they
    have no same-label neighbour. The ceiling is ψ(N) − ⟨ψ(N_l)⟩, about the label entropy in nats.
    Returns a float, or an :class:`MIEstimate` when ``estimate`` or ``null > 0``.
    """
    gen = own_generator(generator)
    xt = as_2d(x, "x")
    ids = _label_ids(labels)
    if ids.numel() != xt.shape[0]:
        raise ValueError(f"x has {xt.shape[0]} samples but labels has {ids.numel()}")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    flags: list[str] = []
    counts = torch.bincount(ids)
    keep = counts[ids] > 1
    if not bool(keep.all()):
        flags.append("dropped_singletons")
        if not bool(keep.any()):
            raise ValueError("every label occurs once: the labels look continuous; use reciperl.analysis.mi")
        xt = xt[keep.to(xt.device)]
        ids = torch.unique(ids[keep], return_inverse=True)[1]
        counts = torch.bincount(ids)
    n = int(ids.numel())
    if counts.numel() > max(10, n // 2) and warn:
        warnings.warn(f"labels have {counts.numel()} distinct values in N={n}: they look continuous; "
                      "consider reciperl.analysis.mi", DegenerateInputWarning, stacklevel=2)
    if bool((counts - 1 < k).any()):
        flags.append("k_clipped")
    xt, fx = prepare(xt, "x", zscore=zscore, noise=noise, generator=gen, warn=False, discrete_check=False)
    flags = fx + flags
    interval: tuple[float, float] | None = None
    if counts.numel() == 1 or "constant_x" in flags:
        if counts.numel() == 1:
            flags.append("constant_labels")
        value, ceiling = 0.0, to_base(_ceiling_nats(ids), base)  # one label: the ceiling is 0 too
        interval = (0.0, 0.0) if null > 0 else None
    else:
        nats, ceiling_nats = _ross_nats(xt, ids, k)
        value, ceiling = to_base(nats, base), to_base(ceiling_nats, base)
        if null > 0:
            perms = [torch.randperm(n, generator=gen, device=gen.device).cpu() for _ in range(null)]
            dist = torch.cdist(xt, xt, p=INF) if n * n <= CHUNK_ELEMS else None  # x is not permuted
            nulls = torch.tensor([_ross_nats(xt, ids[p], k, dist=dist)[0] for p in perms], dtype=F64)
            interval = _interval(nulls, base, null_quantiles)
    if not (estimate or null > 0):
        return value
    return MIEstimate(value=value, n=n, k=k, base=base, ceiling=ceiling, null=interval,
                      flags=finish_flags(value, ceiling, flags))


def ross_from_distances(dist: np.ndarray, ids: np.ndarray, k: int, table: np.ndarray, stacked: bool = False
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Ross's estimator (nats) for a batch of distance matrices: :func:`mi_mixed`'s formula.

    ``dist`` ``(M, N, N)``: each variable's Chebyshev distances (self exactly 0); ``ids`` integer label
    ids, every label at least twice: ``(N,)``, or ``(R, N)`` permutations of one labelling for a
    shuffle test (values ``(M, R)``); with ``stacked``, ``dist`` ``(S, M, N, N)`` holds S batches and
    ``ids`` ``(S, N)`` their labellings (values ``(S, M)``). ``table``: ψ(0 … N). k is clipped to
    N_l − 1 per label. Returns the values and the ceilings ψ(N) − ⟨ψ(N_l)⟩ (one per labelling).
    """
    n = dist.shape[-1]
    same = ids[..., :, None] == ids[..., None, :]  # (…, N, N)
    n_label = same.sum(-1)  # N_{l_i}, (…, N)
    if stacked:
        d, same_b, n_label_b = dist, same[:, None], n_label[:, None]  # (S, M, N, N) against (S, 1, N, N)
    else:
        d = dist if ids.ndim == 1 else dist[:, None]  # (M, 1, N, N) against (R, N, N)
        same_b, n_label_b = same, n_label
    k_i = np.minimum(n_label_b - 1, k)
    kk = int(k_i.max())
    near = np.where(same_b, d, INF)  # distances to the samples of the same label only; self (0) first
    if int(k_i.min()) == kk:  # every label has more than k samples: one selection
        d_k = np.partition(near, kk, axis=-1)[..., kk]
    else:
        part = np.partition(near, list(range(kk + 1)), axis=-1)
        idx = np.broadcast_to(k_i[..., None], near.shape[:-1] + (1,))
        d_k = np.take_along_axis(part, idx, -1)[..., 0]
    m = np.count_nonzero(d <= np.nextafter(d_k, 0.0)[..., None], axis=-1)  # any label closer, self included
    ceiling = table[n] - table[n_label].mean(-1)
    base = (ceiling[:, None] if stacked else ceiling) + table[k_i].mean(-1)
    return base - table[m].mean(-1), ceiling


def label_ids(labels: Any) -> tuple[np.ndarray, np.ndarray]:
    """Integer ids 0..C−1 of the distinct labels (rows, for 2-D labels) and their counts (numpy)."""
    t = labels.detach().cpu().numpy() if isinstance(labels, Tensor) else np.asarray(labels)
    if t.ndim == 1 and t.size and np.issubdtype(t.dtype, np.integer) and 0 <= t.min() and t.max() < 64:
        counts = np.bincount(t)  # small non-negative integers (actions): counted directly
        if counts.all():
            return t.astype(np.int64, copy=False), counts
    flat = t.reshape(t.shape[0], -1)
    _, ids = np.unique(flat, axis=0, return_inverse=True)
    ids = ids.reshape(-1).astype(np.int64)
    return ids, np.bincount(ids)


class BatchMixed:
    """KSG on the pairs of continuous variables and Ross's estimator on the pairs (a, label), for one
    small batch at a time, sharing one preparation (z-scoring, noise, distance matrices).

    The Information Plane's per-step engine (:class:`~reciperl.analysis.recorder.InformationPlaneRecorder`):
    with ``label=None`` (or no pair naming it) every pair is KSG (:class:`~reciperl.analysis.ksg.BatchKSG`),
    the label included as a variable. The numbers equal :func:`~reciperl.analysis.ksg.mi_pairs` and
    :func:`mi_mixed` for the same noise.

    Args:
        names: the variables, in noise-draw order (the label, when Ross's, is not among them).
        pairs: every pair, in output order; those naming ``label`` go to Ross's estimator.
        label: the name of the discrete label variable, or None (every pair KSG).
        k, base, zscore, noise: as :func:`~reciperl.analysis.ksg.mi`.
    """

    def __init__(self, names: Sequence[str], pairs: Sequence[tuple[str, str]], label: str | None = None,
                 k: int = 3, base: float = 2, zscore: bool = False, noise: float = 1e-10) -> None:
        self.pairs = [tuple(p) for p in pairs]
        self.label = label
        self.label_pairs = [p for p in self.pairs if label is not None and label in p]
        self.ksg_pairs = [p for p in self.pairs if p not in self.label_pairs]
        x_side = [a if b == label else b for a, b in self.label_pairs]
        used = {x for p in self.ksg_pairs for x in p} | set(x_side)
        self.names = [name for name in names if name in used]
        self.k, self.base, self.zscore, self.noise = k, base, zscore, noise
        self.engine = BatchKSG(self.names, self.ksg_pairs, k=k, base=base, zscore=zscore, noise=noise)
        index = {name: i for i, name in enumerate(self.names)}
        self.im = np.array([index[x] for x in x_side], dtype=np.int64)
        self.order = np.array([self.pairs.index(p) for p in self.ksg_pairs + self.label_pairs], dtype=np.int64)

    def __call__(self, variables: Mapping[str, Any], labels: Any = None, generator: torch.Generator | None = None,
                 null: int = 0, null_quantiles: tuple[float, float] = (0.05, 0.95)) -> dict[str, Any]:
        """Estimates of every pair on one batch.

        Returns ``{"values": (P,) numpy in log(base) units, "null": {pair: (lo, hi)} (when null > 0),
        "label_ceiling": Ross's ψ(N) − ⟨ψ(N_l)⟩ in log(base) units (when there are label pairs)}``.
        Draw order from ``generator``: the variables' noise, then the KSG permutations, then the label
        permutations.
        """
        gen = own_generator(generator)
        dist, constant = self.engine.prepare(variables, gen)
        n = dist.shape[-1]
        out: dict[str, Any] = {"n": n, "null": {}}
        vals = [self.engine.estimate(dist, constant)]
        if null > 0 and self.ksg_pairs:
            q = self.engine.null(dist, constant, null, gen, null_quantiles)
            out["null"].update({p: (float(lo), float(hi)) for p, (lo, hi) in zip(self.ksg_pairs, q)})
        if self.label_pairs:
            vals.append(self._ross(out, dist, constant, variables, labels, gen, null, null_quantiles))
        v = np.concatenate(vals)
        res = np.empty_like(v)
        res[self.order] = v
        out["values"] = res
        return out

    def many(self, batches: Sequence[tuple[Mapping[str, Any], Any]], generator: torch.Generator | None = None
             ) -> dict[str, Any]:
        """The estimates of S batches of equal shape (``[(variables, labels), …]``) at once: what S
        calls of ``self(variables, labels, generator)`` without a shuffle test give, in one stacked
        operation (:meth:`~reciperl.analysis.ksg.BatchKSG.prepare_stack`). Returns ``{"values":
        (S, P), "label_ceiling": (S,) (NaN without label pairs)}``.
        """
        gen = own_generator(generator)
        shapes = {tuple(np.shape(v[name]) for name in self.names) for v, _ in batches}
        if len(shapes) > 1:  # batches of different sizes: one at a time
            rows = [self(v, lab, gen) for v, lab in batches]
            return {"values": np.stack([r["values"] for r in rows]),
                    "label_ceiling": np.array([r.get("label_ceiling", np.nan) for r in rows])}
        dist, constant = self.engine.prepare_stack([v for v, _ in batches], gen)
        s_ = len(batches)
        vals = [self.engine.estimate(dist, constant)]  # (S, P_ksg)
        ceilings = np.full(s_, np.nan)
        if self.label_pairs:
            if any(lab is None for _, lab in batches):
                raise ValueError(f"pairs with the label {self.label!r} need labels")
            ross = np.empty((s_, len(self.label_pairs)))
            parsed = [label_ids(lab) for _, lab in batches]
            regular = [i for i, (_, c) in enumerate(parsed) if len(c) > 1 and c.min() > 1]
            if regular:
                ids = np.stack([parsed[i][0] for i in regular])  # (S', N)
                dm = dist[regular][:, self.im]  # (S', M, N, N)
                v, c = ross_from_distances(dm, ids, self.k, self.engine.table(ids.shape[1]), stacked=True)
                keep = ~constant[regular][:, self.im]
                ross[regular] = v * keep / self.engine.log_base
                ceilings[regular] = c / self.engine.log_base
            for i in sorted(set(range(s_)) - set(regular)):  # one label, or a label seen once: as __call__
                out: dict[str, Any] = {"null": {}}
                ross[i] = self._ross(out, dist[i], constant[i], batches[i][0], batches[i][1], gen, 0, (0.05, 0.95))
                ceilings[i] = out["label_ceiling"]
            vals.append(ross)
        v = np.concatenate(vals, axis=1)
        res = np.empty_like(v)
        res[:, self.order] = v
        return {"values": res, "label_ceiling": ceilings}

    def _ross(self, out: dict[str, Any], dist: np.ndarray, constant: np.ndarray, variables: Mapping[str, Any],
              labels: Any, gen: torch.Generator, null: int, quantiles: tuple[float, float]) -> np.ndarray:
        if labels is None:
            raise ValueError(f"pairs with the label {self.label!r} need labels")
        ids, counts = label_ids(labels)
        log_base = self.engine.log_base
        pairs = self.label_pairs
        if len(counts) == 1:  # one label in this batch: no information, ceiling 0
            out["label_ceiling"] = 0.0
            if null > 0:
                out["null"].update({p: (0.0, 0.0) for p in pairs})
            return np.zeros(len(pairs))
        if counts.min() == 1:
            # a label seen once is dropped and x prepared again without it: mi_mixed itself (rare)
            vals = []
            for a, b in pairs:
                x = variables[a if b == self.label else b]
                e = mi_mixed(x, labels, k=self.k, base=self.base, zscore=self.zscore, noise=self.noise, generator=gen,
                             null=null, estimate=True, warn=False)
                vals.append(e.value)
                if null > 0:
                    out["null"][(a, b)] = e.null
                out["label_ceiling"] = e.ceiling
            return np.array(vals)
        table = self.engine.table(ids.size)
        dm = dist[self.im]
        keep = ~constant[self.im]
        vals, ceiling = ross_from_distances(dm, ids, self.k, table)
        out["label_ceiling"] = float(ceiling) / log_base
        if null > 0:
            perms = torch.stack([torch.randperm(ids.size, generator=gen, device=gen.device).cpu()
                                 for _ in range(null)]).numpy()
            nv, _ = ross_from_distances(dm, ids[perms], self.k, table)  # (M, R)
            qs = np.quantile(nv * keep[:, None] / log_base, quantiles, axis=1).T
            out["null"].update({p: (float(lo), float(hi)) for p, (lo, hi) in zip(pairs, qs)})
        return vals * keep / log_base


__all__ = ["BatchMixed", "entropy_discrete", "label_ids", "mi_mixed", "ross_from_distances"]
