r"""The Information Plane recorder: MI between observations, every hidden layer, the action logits and
reference labels, after every optimiser step of any run.

The protocol of "Analysis of the Information Plane for Deep Reinforcement Learning Using Proximal
Policy Optimization": after each optimiser step, on that step's minibatch and without gradients,

* X = the minibatch's raw observations, h_1 … h_L = the output of every hidden layer of the actor
  (:meth:`~reciperl.nn.actor_critic.ActorCritic.actor_activations`), Ŷ = the actor head's output (the
  action logits; the mean for a Gaussian policy), Y = reference labels (by default the LQR
  controller's actions on CartPole, :class:`~reciperl.experts.lqr.CartPoleLQR`; or any policy given;
  the pairs with Y are skipped when there is none);
* the mutual information of every pair (a, b), a in [X, h_1 … h_L] and b later in
  [X, h_1 … h_L, Ŷ, Y] (with ``critic=True`` also the critic's layers c_1 … c_L and its value V);
* averaged over the minibatches of an update epoch: one row per epoch, together with the loss
  components (clipped surrogate, value, entropy), the gradient norms before clipping and the mean
  absolute weights of every layer of actor and critic.

Estimators (``estimator=``):

* ``"mixed"`` (default): KSG (Kraskov, Stögbauer & Grassberger 2004, "Estimating mutual
  information", algorithm 1, as :func:`~reciperl.analysis.ksg.mi_pairs`) for every pair of
  continuous variables, and Ross's estimator (:func:`~reciperl.analysis.mixed.mi_mixed`) for the
  pairs with a discrete label Y. The table says so (``label_estimator``).
* ``"ksg"``: KSG on every pair, the label included, as NPEET and the paper do. KSG between a
  32-dimensional layer and a binary label is ~0 whatever the dependence (see
  :mod:`reciperl.analysis.mixed`): kept to show that artefact.
* ``"binning"``: Shwartz-Ziv & Tishby 2017, "Opening the Black Box of Deep Neural Networks via
  Information": 30 edges on [−1, 1] for tanh layers, a fixed width 2/29 for unbounded variables
  (Ŷ, V), each distinct input its own symbol, plug-in entropies; ceiling log2 N.

Every row carries N, k, the KSG saturation ceiling ψ(N) − ψ(k+1) (4.18 bits at N = 64, k = 3), the
label estimator's ceiling, and a shuffle-test null interval (5–95 % of 16 permutations) for every
pair, measured on the first minibatch of every update (it depends on the marginals only, which change
slowly; per epoch it would cost as much as the estimates themselves). Because 64 samples cap every KSG estimate at 4.18 bits, the same pairs are
also measured on a fixed probe set (by default 512 test-stage states, ceiling 7.19 bits, see
:func:`~reciperl.analysis.test_stage.probe_states`) once per update, at its last epoch, or every
``probe_every`` epochs. KSG costs O(N²) per pair: 2048 states take ~1 s per measurement on one CPU
core, so 2048 states after every epoch (490 epochs in 1e5 steps) would multiply the run's wall time.

Measuring never changes training: everything runs under ``torch.no_grad``, the estimators' noise
and permutations come from the recorder's own generator, no tensor handed in is modified, and the
reference labels are deterministic. Final weights are bit-identical to a run without the recorder
(tests/analysis/test_recorder.py checks it).

Cost: the per-step work is shared: one z-scoring and noise draw for all variables, one Chebyshev
distance matrix per variable, the k-th neighbour of every KSG pair and of every label pair in one
batched selection (the numbers equal :func:`~reciperl.analysis.ksg.mi_pairs` and
:func:`~reciperl.analysis.mixed.mi_mixed` for the same noise). About 1 ms of CPU per optimiser step
for the 9 pairs of a 32-32 actor on 64 samples (benchmarks/infoplane_overhead.py measures a whole run).
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor, nn

from reciperl.io.checkpoint import write_atomic
from reciperl.analysis.binning import bin_layer
from reciperl.analysis.estimate import SATURATION_FRACTION
from reciperl.analysis.ksg import INF, _psi_table, ksg_from_distances
from reciperl.analysis.mixed import mi_mixed
from reciperl.learn.callbacks import Callback, OptimizerStep

if TYPE_CHECKING:  # pragma: no cover
    from reciperl.analysis.test_stage import TestStageRecorder
    from reciperl.learn.runner import Runner
    from reciperl.learn.storage import Rollout
    from reciperl.nn.actor_critic import ActorCritic

F64 = torch.float64
LN2 = math.log(2.0)
ESTIMATORS = ("mixed", "ksg", "binning")
#: binning width for unbounded variables: the bin width of 30 edges on [-1, 1]
UNBOUNDED_WIDTH = 2.0 / 29.0


def pair_key(a: str, b: str) -> str:
    """Column suffix of the pair (a, b): ``"X_h1"`` for I(X;h1)."""
    return f"{a}_{b}"


def information_pairs(hidden: int, label: bool = True, critic_hidden: int = 0) -> list[tuple[str, str]]:
    """The pairs (a, b): a in [X, h1 … hL], b later in [X, h1 … hL, Yhat, Y] (and the critic's
    [X, c1 … cL] against later [c1 … cL, V] when ``critic_hidden`` > 0)."""
    a_side = ["X"] + [f"h{i}" for i in range(1, hidden + 1)]
    b_side = a_side + ["Yhat"] + (["Y"] if label else [])
    pairs = [(a, b) for i, a in enumerate(a_side) for b in b_side[i + 1:]]
    if critic_hidden:
        ca = ["X"] + [f"c{i}" for i in range(1, critic_hidden + 1)]
        cb = ca + ["V"]
        pairs += [(a, b) for i, a in enumerate(ca) for b in cb[i + 1:]]
    return pairs


def ksg_ceiling_bits(n: int, k: int) -> float:
    """ψ(N) − ψ(k+1) in bits: the largest value KSG returns at this N and k."""
    t = _psi_table(n)
    return float(t[n] - t[k + 1]) / LN2


# ----------------------------------------------------------------------------- batched estimators
def ross_from_distances(D: Tensor, ids: Tensor, k: int, table: Tensor) -> tuple[Tensor, Tensor]:
    """Ross's continuous–discrete estimator (nats) for a batch of distance matrices.

    ``D`` ``(M, N, N)``: each variable's Chebyshev distances; ``ids`` ``(N,)`` or ``(R, N)`` label ids
    (every label at least twice; ``R`` label permutations for a shuffle test). Returns values
    ``(M,)`` or ``(M, R)`` and the ceilings ψ(N) − ⟨ψ(N_l)⟩ (``()`` or ``(R,)``), exactly
    :func:`reciperl.analysis.mixed.mi_mixed`'s formula (k clipped to N_l − 1 per label).
    """
    n = D.shape[-1]
    counts = torch.bincount(ids.reshape(-1)[:n])  # permutations keep the counts
    n_label = counts[ids]  # (…, N)
    k_i = torch.clamp(n_label - 1, max=k)
    kmax = int(k_i.max())
    same = ids[..., :, None] == ids[..., None, :]  # (…, N, N)
    if ids.dim() == 2:
        D = D[:, None]  # (M, 1, N, N) against (R, N, N)
    near = D.masked_fill(~same, INF).topk(kmax + 1, dim=-1, largest=False, sorted=True).values
    idx = k_i.expand(near.shape[:-1]).unsqueeze(-1)
    d_k = near.gather(-1, idx)
    radius = torch.nextafter(d_k, torch.zeros_like(d_k))
    m = (D <= radius).sum(-1)  # (M, [R,] N), self included
    ceiling = table[n] - table[n_label].mean(-1)
    return ceiling + table[k_i].mean(-1) - table.take(m).mean(-1), ceiling


def _label_ids(labels: Tensor) -> tuple[Tensor, list[int]]:
    """Ids 0..C−1 of the distinct labels (rows) and their counts."""
    if labels.dim() == 1 and not torch.is_floating_point(labels) and labels.device.type == "cpu":
        lab = labels.numpy()
        if lab.size and 0 <= lab.min() and lab.max() < 64:  # small non-negative integers (actions): counted directly
            counts = np.bincount(lab)
            if counts.all():
                return labels, counts.tolist()
    flat = labels.reshape(labels.shape[0], -1)
    ids = torch.unique(flat, dim=0, return_inverse=True)[1] if flat.shape[1] > 1 else torch.unique(flat[:, 0], return_inverse=True)[1]
    return ids, torch.bincount(ids).tolist()


def _binned_ids(t: Tensor, bounded: bool) -> Tensor:
    return bin_layer(t, bins=30, low=-1.0, high=1.0) if bounded else bin_layer(t, width=UNBOUNDED_WIDTH)


def _plugin_entropy(ids: Tensor) -> float:
    p = torch.bincount(ids).to(F64)
    p = p[p > 0] / ids.numel()
    return float(-(p * p.log()).sum())


def _joint_ids(a: Tensor, b: Tensor) -> Tensor:
    return torch.unique(a * (int(b.max()) + 1) + b, return_inverse=True)[1]


class _Measure:
    """One set of variables → MI of the pairs (bits, a ``(P,)`` tensor in the order of ``pairs``)."""

    def __init__(self, pairs: Sequence[tuple[str, str]], estimator: str, label_discrete: bool, k: int,
                 zscore: bool, noise: float, generator: torch.Generator) -> None:
        self.pairs, self.estimator, self.k, self.zscore, self.noise, self.gen = list(pairs), estimator, k, zscore, noise, generator
        # which pairs go to Ross's estimator: those with a discrete label, unless plain KSG is asked for
        self.label_pairs = [p for p in self.pairs if "Y" in p and label_discrete and estimator == "mixed"]
        self.ksg_pairs = [p for p in self.pairs if p not in self.label_pairs]
        self._tables: dict[int, Tensor] = {}
        self._layout: dict[tuple, dict[str, Any]] = {}

    def table(self, n: int) -> Tensor:
        t = self._tables.get(n)
        if t is None:
            t = self._tables[n] = _psi_table(n)
        return t

    def __call__(self, v: dict[str, Tensor], labels: Tensor | None, null: int = 0) -> dict[str, Any]:
        if self.estimator == "binning":
            return self._binning(v, labels)
        return self._knn(v, labels, null)

    def layout(self, v: dict[str, Tensor]) -> dict[str, Any]:
        """Index tensors for this set of variable shapes (cached: they are the same every step)."""
        n = next(iter(v.values())).shape[0]
        key = (n,) + tuple((name, t.numel() // max(1, n)) for name, t in v.items())
        lay = self._layout.get(key)
        if lay is not None:
            return lay
        used = {x for p in self.ksg_pairs for x in p} | {a for a, _ in self.label_pairs}
        cont = [name for name in v if name in used]
        dims = [int(v[name][0].numel()) for name in cont]
        bounds = [0]
        for d in dims:
            bounds.append(bounds[-1] + d)
        spans = list(zip(bounds[:-1], bounds[1:]))
        # the noise of prepare_many: variable j takes the consecutive block [N·lo_j, N·hi_j) as (N, d_j)
        gidx = torch.cat([torch.arange(n * lo, n * hi).view(n, hi - lo) for lo, hi in spans], 1)
        col_var = torch.zeros(bounds[-1], len(cont), dtype=F64)
        for j, (lo, hi) in enumerate(spans):
            col_var[lo:hi, j] = 1.0
        index = {name: j for j, name in enumerate(cont)}
        lay = {"n": n, "cont": cont, "spans": spans, "gidx": gidx, "col_var": col_var, "dims": torch.tensor(dims, dtype=F64),
               "ia": torch.tensor([index[a] for a, _ in self.ksg_pairs], dtype=torch.long),
               "ib": torch.tensor([index[b] for _, b in self.ksg_pairs], dtype=torch.long),
               "im": torch.tensor([index[a] for a, _ in self.label_pairs], dtype=torch.long),
               "order": torch.tensor([self.pairs.index(p) for p in self.ksg_pairs + self.label_pairs], dtype=torch.long)}
        for name in ("ia", "ib", "im", "order", "gidx", "col_var", "dims"):
            lay[f"{name}_np"] = lay[name].numpy()
        self._layout[key] = lay
        return lay

    def prepare(self, v: dict[str, Tensor], lay: dict[str, Any]) -> tuple[Tensor, Tensor]:
        """z-score and noise every variable at once, exactly as :func:`~reciperl.analysis.ksg.prepare_many`
        (same operations, same noise layout); returns the ``(V, N, N)`` Chebyshev distances and a
        ``(V,)`` bool of constant variables."""
        n = lay["n"]
        z = torch.cat([v[name].reshape(n, -1) for name in lay["cont"]], 1).to(F64)
        if not bool(torch.isfinite(z).all()):
            bad = [name for name in lay["cont"] if not bool(torch.isfinite(v[name]).all())]
            raise ValueError(f"NaN or infinite values in {bad}")
        const_cols = z.amax(0) == z.amin(0)
        if self.zscore:
            std = z.std(0, correction=0)
            std = torch.where(const_cols, torch.ones_like(std), std)
            z = ((z - z.mean(0)) / std).masked_fill(const_cols, 0.0)
        if self.noise:
            u = self.noise * torch.rand((n * z.shape[1],), generator=self.gen, dtype=F64)
            z = z + u[lay["gidx"]]
        D = torch.stack([torch.cdist(z[:, lo:hi], z[:, lo:hi], p=INF) for lo, hi in lay["spans"]])
        constant = (const_cols.to(F64) @ lay["col_var"]) == lay["dims"]
        return D, constant

    # -- KSG + Ross on shared distance matrices
    def _knn(self, v: dict[str, Tensor], labels: Tensor | None, null: int) -> dict[str, Any]:
        k, lay = self.k, self.layout(v)
        n = lay["n"]
        ids = counts = None
        if self.label_pairs:
            assert labels is not None
            ids, counts = _label_ids(labels)
        if null == 0 and (not self.label_pairs or (len(counts) > 1 and min(counts) > 1)):
            return self._fast(v, lay, ids, counts)  # the per-step path
        D, constant = self.prepare(v, lay)
        table = self.table(n)
        out: dict[str, Any] = {"n": n, "null": {}}
        parts = []
        if self.ksg_pairs:
            Da, Db = D.index_select(0, lay["ia"]), D.index_select(0, lay["ib"])
            keep = ~(constant[lay["ia"]] | constant[lay["ib"]])
            parts.append(ksg_from_distances(Da, Db, k, table) * keep / LN2)
            if null > 0:
                self._ksg_null(out, D, constant, lay, table, null)
        if self.label_pairs:
            assert labels is not None
            parts.append(self._ross(out, D, lay, constant, labels, null, v, ids=ids, counts=counts))
        vals = torch.cat(parts) if len(parts) > 1 else parts[0]
        out["values"] = torch.empty_like(vals).index_copy_(0, lay["order"], vals)
        return out

    def _fast(self, v: dict[str, Tensor], lay: dict[str, Any], ids: Tensor | None, counts: list[int] | None) -> dict[str, Any]:
        """Every KSG pair and every Ross label pair of one set of variables, with their numbers equal
        to :func:`~reciperl.analysis.ksg.mi_pairs` and :func:`~reciperl.analysis.mixed.mi_mixed` (same
        z-scoring, same noise from the same generator, the same neighbour counts; a value may differ
        in its last bit only, from numpy's instead of torch's summation order).

        On 64 samples the work is ~25 array operations, so their per-call overhead is the cost: numpy
        here (half torch's time per step), torch's ``cdist`` for the Chebyshev distances, and
        ``np.partition`` for the k-th neighbour (one O(N) selection instead of a top-k).
        """
        k, n = self.k, lay["n"]
        z = np.concatenate([v[name].detach().cpu().numpy().reshape(n, -1) for name in lay["cont"]], 1).astype(np.float64)
        if not np.isfinite(z).all():
            bad = [name for name in lay["cont"] if not bool(torch.isfinite(v[name]).all())]
            raise ValueError(f"NaN or infinite values in {bad}")
        cc = z.max(0) == z.min(0)
        if self.zscore:  # as prepare_many: constant columns stay exactly 0, never divided by 0
            std = z.std(0)
            std[cc] = 1.0
            z = (z - z.mean(0)) / std
            z[:, cc] = 0.0
        if self.noise:
            u = torch.rand((n * z.shape[1],), generator=self.gen, dtype=F64).numpy()
            z = z + self.noise * u[lay["gidx_np"]]
        zt = torch.from_numpy(z)
        D = np.stack([torch.cdist(zt[:, lo:hi], zt[:, lo:hi], p=INF).numpy() for lo, hi in lay["spans"]])  # (V, N, N)
        constant = (cc.astype(np.float64) @ lay["col_var_np"]) == lay["dims_np"]
        table = self.table(n).numpy()
        ia, ib, im = lay["ia_np"], lay["ib_np"], lay["im_np"]
        P, M = len(ia), len(im)
        diag = np.arange(n)
        out: dict[str, Any] = {"n": n, "null": {}}
        step = max(1, _BATCH_ELEMS // (n * n))  # matrices per batch: memory stays O(batch · N²)
        parts = []
        if P:
            nx, ny = [], []
            for s0 in range(0, P, step):
                Da, Db = D[ia[s0:s0 + step]], D[ib[s0:s0 + step]]
                J = np.maximum(Da, Db)  # the joint max-norm distances
                J[:, diag, diag] = INF  # self (distance exactly 0) is no neighbour
                r = np.nextafter(np.partition(J, k - 1, axis=-1)[..., k - 1], 0.0)[..., None]  # strict radius below ε_i
                nx.append((Da <= r).sum(-1))
                ny.append((Db <= r).sum(-1))
            ksg = table[k] + table[n] - table[np.concatenate(nx)].mean(-1) - table[np.concatenate(ny)].mean(-1)
            parts.append(np.where(constant[ia] | constant[ib], 0.0, ksg))
        if M:
            assert ids is not None and counts is not None
            idn = ids.numpy()
            n_label = np.asarray(counts)[idn]
            k_i = np.minimum(n_label - 1, k)  # Ross: the k-th same-label neighbour, k clipped to N_l − 1
            kk = int(k_i.max())
            same = idn[:, None] == idn[None, :]
            ross = []
            for s0 in range(0, M, step):
                Dm = D[im[s0:s0 + step]]
                J = np.where(same, Dm, INF)  # distances to the samples of the same label only
                J[:, diag, diag] = INF
                if int(k_i.min()) == kk:  # every label has more than k samples: one selection
                    d_k = np.partition(J, kk - 1, axis=-1)[..., kk - 1]
                else:
                    part = np.partition(J, list(range(kk)), axis=-1)
                    d_k = np.take_along_axis(part, np.broadcast_to((k_i - 1)[None, :, None], (J.shape[0], n, 1)), -1)[..., 0]
                m = (Dm <= np.nextafter(d_k, 0.0)[..., None]).sum(-1)  # samples of any label closer, self included
                ross.append(table[m].mean(-1))
            ceiling = table[n] - table[n_label].mean()
            vals = ceiling + table[k_i].mean() - np.concatenate(ross)
            parts.append(np.where(constant[im], 0.0, vals))
            out["label_ceiling"] = ceiling / LN2
        vals = np.concatenate(parts) / LN2
        res = np.empty_like(vals)
        res[lay["order_np"]] = vals
        out["values"] = torch.from_numpy(res)
        return out

    def _ksg_null(self, out: dict[str, Any], D: Tensor, constant: Tensor, lay: dict[str, Any], table: Tensor, null: int) -> None:
        n = lay["n"]
        Da, Db = D.index_select(0, lay["ia"]), D.index_select(0, lay["ib"])
        keep = ~(constant[lay["ia"]] | constant[lay["ib"]])
        perms = torch.stack([torch.randperm(n, generator=self.gen) for _ in range(null)])  # (R, N)
        Dbp = Db[:, perms[:, :, None], perms[:, None, :]]  # (P, R, N, N)
        nv = ksg_from_distances(Da[:, None].expand_as(Dbp), Dbp, self.k, table) * keep[:, None] / LN2
        for p, (lo, hi) in zip(self.ksg_pairs, torch.quantile(nv, _Q, dim=1).T.tolist()):
            out["null"][p] = (lo, hi)

    def _ross(self, out: dict[str, Any], D: Tensor, lay: dict[str, Any], constant: Tensor, labels: Tensor,
              null: int, v: dict[str, Tensor], ids: Tensor | None = None, counts: list[int] | None = None) -> Tensor:
        """Ross's estimator on the label pairs (and their shuffle test when ``null``)."""
        pairs = self.label_pairs
        if ids is None or counts is None:
            ids, counts = _label_ids(labels)
        c = counts
        if len(c) == 1:  # one label in this minibatch: no information, ceiling 0
            out["label_ceiling"] = 0.0
            if null > 0:
                out["null"].update({p: (0.0, 0.0) for p in pairs})
            return torch.zeros(len(pairs), dtype=F64)
        if min(c) == 1:
            # a label seen once is dropped and x z-scored again without it: mi_mixed itself (rare)
            vals = []
            for a, _ in pairs:
                e = mi_mixed(v[a], labels, k=self.k, zscore=self.zscore, noise=self.noise, generator=self.gen,
                             null=null, estimate=True, warn=False)
                vals.append(e.value)
                if null > 0:
                    out["null"][(a, "Y")] = e.null
                out["label_ceiling"] = e.ceiling
            return torch.tensor(vals, dtype=F64)
        table = self.table(ids.numel())
        Dm = D.index_select(0, lay["im"])
        keep = ~constant[lay["im"]]
        vals, ceiling = ross_from_distances(Dm, ids, self.k, table)
        out["label_ceiling"] = ceiling / LN2
        if null > 0:
            perms = torch.stack([torch.randperm(ids.numel(), generator=self.gen) for _ in range(null)])
            nv, _ = ross_from_distances(Dm, ids[perms], self.k, table)  # (M, R)
            nv = nv * keep[:, None] / LN2
            for p, (lo, hi) in zip(pairs, torch.quantile(nv, _Q, dim=1).T.tolist()):
                out["null"][p] = (lo, hi)
        return vals * keep / LN2

    # -- binning
    def _binning(self, v: dict[str, Tensor], labels: Tensor | None) -> dict[str, Any]:
        ids: dict[str, Tensor] = {}
        n = next(iter(v.values())).shape[0]
        for name, t in v.items():
            if name in ("X", "Y"):
                ids[name] = torch.unique(t.to(F64).reshape(n, -1), dim=0, return_inverse=True)[1]  # each distinct row a symbol
            else:
                ids[name] = _binned_ids(t, bounded=name[0] in "hc")
        h = {name: _plugin_entropy(i) for name, i in ids.items()}
        vals = [(h[a] + h[b] - _plugin_entropy(_joint_ids(ids[a], ids[b]))) / LN2 for a, b in self.pairs]
        return {"n": n, "null": {}, "values": torch.tensor(vals, dtype=F64),
                "patterns": {name: int(i.max()) + 1 for name, i in ids.items() if name[0] in "hc"}}


_Q = torch.tensor([0.05, 0.95], dtype=F64)
#: float64 elements per batch of distance matrices in the per-step path (64 MiB): 2048 pairs of
#: 64 samples at once, one pair at a time for a 2048-state probe
_BATCH_ELEMS = 2**23


# ----------------------------------------------------------------------------------- the recorder
def _linear_layers(model: "ActorCritic", critic: bool) -> list[tuple[str, nn.Linear]]:
    """(name, Linear) of the actor (``actor.0``, ``actor.1``, …, ``actor.head``) or the critic."""
    trunk = model.actor_trunk if not critic else model.critic_trunk
    head = model.actor_head if not critic else model.critic_head
    side = "critic" if critic else "actor"
    out = [] if trunk is None else [(f"{side}.{i}", m) for i, m in enumerate(m for m in trunk.modules() if isinstance(m, nn.Linear))]
    return out + [(f"{side}.head", head)]


class InformationPlaneRecorder(Callback):
    """Records the Information Plane of a run, one row per update epoch (see the module doc).

    Args:
        reference: labels Y: ``"auto"`` (the LQR controller on CartPole ids, none elsewhere), None, or
            a policy ``obs [B, D] -> actions [B]`` (integer actions are a discrete label).
        estimator: ``"mixed"`` (KSG, Ross for label pairs), ``"ksg"`` or ``"binning"``.
        k: KSG neighbours (3 as in NPEET).
        zscore: z-score every dimension before KSG (see :mod:`reciperl.analysis.ksg`).
        critic: also measure the critic's layers and value.
        null: permutations of the shuffle test, run on the first minibatch of every update (its
            interval goes into that update's first row; 0: none).
        probe: the probe set: a tensor of raw observations, a number of test-stage states drawn at
            training start (:func:`~reciperl.analysis.test_stage.probe_states`; CartPole ids or any
            Gymnasium id; for an env that is no Gymnasium id, that many observations of the first
            rollout), or None.
        probe_every: measure the probe every this many epochs (None: once per update, at its last epoch).
        test_stage: a :class:`~reciperl.analysis.test_stage.TestStageRecorder` whose last mean return
            goes into each row, and whose stage draws the probe.
        path: the CSV file, appended at the end of every iteration (None: keep rows in memory).
        seed: seed of the recorder's own generator (noise, permutations, the probe subsample).
        env_id: the env id when the recorder runs without a runner (``reference="auto"`` uses it).
        agent: the learner to record in a multi-agent run (e.g. ``"defender"`` of a self-play run);
            None records the one learner of a single-agent run.
    """

    wants_gradients = True
    state_key = "infoplane"  # its state in checkpoints (see state_dict)

    def __init__(self, reference: Callable[[Tensor], Tensor] | str | None = "auto", estimator: str = "mixed",
                 k: int = 3, zscore: bool = True, critic: bool = False, null: int = 16,
                 probe: Tensor | int | None = 512, probe_every: int | None = None,
                 test_stage: "TestStageRecorder | None" = None, path: str | Path | None = None, seed: int = 0,
                 noise: float = 1e-10, env_id: str | None = None, agent: str | None = None) -> None:
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {', '.join(ESTIMATORS)}, got {estimator!r}")
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.reference_spec, self.estimator, self.k, self.zscore, self.critic = reference, estimator, k, zscore, critic
        self.null, self.probe_spec, self.probe_every, self.test_stage = null, probe, probe_every, test_stage
        self.path = Path(path) if path is not None else None
        self.seed, self.noise, self.env_id, self.agent = seed, noise, env_id, agent
        self.generator = torch.Generator()
        self.generator.manual_seed(seed)
        self.reference: Callable[[Tensor], Tensor] | None = None
        self.reference_name = ""
        self.probe: Tensor | None = probe if isinstance(probe, Tensor) else None
        self.rows: list[dict[str, Any]] = []
        self.columns: list[str] | None = None
        self.seconds = 0.0  # time spent measuring (steps, probe, rows)
        self.steps_measured = 0
        self.probe_seconds = 0.0
        self._ready = False
        self._pending: list[dict[str, Any]] = []  # rows of the current iteration, written at its end
        self._acc: dict[str, Any] | None = None
        self._iteration = 0
        self._global_step: int | None = None
        self._global_epoch = 0
        self._pending_model: Any = None

    # ------------------------------------------------------------------ setup
    def on_training_start(self, runner: "Runner") -> None:
        self.env_id = self.env_id or runner.env_id
        self._iteration = runner.iteration
        if self.agent is not None and self.agent not in runner.learners:
            raise ValueError(f"InformationPlaneRecorder(agent={self.agent!r}): this run's learners are {', '.join(runner.learners)}")
        model = runner.learners[self.agent].model if self.agent is not None else runner.model
        self._setup(model)
        if isinstance(self.probe_spec, int) and self.probe is None and self.probe_spec > 0:
            self.probe = self._draw_probe(model, self.probe_spec)

    def _draw_probe(self, model: "ActorCritic", n: int) -> Tensor | None:
        """Test-stage states (the initial policy's and the reference's); None when the env id cannot
        run a test stage (a custom env factory): then the probe is drawn from the first rollout."""
        from reciperl.analysis.test_stage import TestStage, probe_states

        stage = self.test_stage.stage if self.test_stage is not None else None
        try:
            if stage is None:
                stage = TestStage(str(self.env_id))
            return probe_states(stage, n, model=model, reference=self.reference, seed=self.seed)
        except Exception:  # noqa: BLE001 - no Gymnasium id: fall back to the first rollout's observations
            return None

    def _setup(self, model: "ActorCritic") -> None:
        if self._ready:
            return
        self._ready = True
        spec = self.reference_spec
        if spec == "auto":
            from reciperl.analysis.test_stage import CARTPOLE_IDS

            if self.env_id in CARTPOLE_IDS and model.obs_dim == 4:
                from reciperl.experts.lqr import CartPoleLQR

                self.reference, self.reference_name = CartPoleLQR(), "lqr"
        elif isinstance(spec, str):
            from reciperl.experts import make_expert

            self.reference = make_expert(spec)
            self.reference_name = spec
        elif spec is not None:
            self.reference, self.reference_name = spec, getattr(spec, "name", type(spec).__name__)
        self.label_discrete = True
        if self.reference is not None:
            with torch.no_grad():
                y = self.reference(torch.zeros(2, model.obs_dim))
            self.label_discrete = not torch.is_floating_point(torch.as_tensor(y))
        self.hidden = len(model.actor_activations(torch.zeros(1, model.obs_dim)))
        self.critic_hidden = len(model.critic_activations(torch.zeros(1, model.obs_dim))) if self.critic else 0
        self.pairs = information_pairs(self.hidden, self.reference is not None, self.critic_hidden)
        self.measure = _Measure(self.pairs, self.estimator, self.label_discrete, self.k, self.zscore, self.noise, self.generator)
        self.label_estimator = "" if self.reference is None else (
            "binning" if self.estimator == "binning" else ("mixed" if self.measure.label_pairs else "ksg"))
        # layers: names, and per flat parameter buffer its segments (one per parameter, in the
        # buffer's order, which is policy_parameters() / value_parameters()) and their layers
        self.layers = _linear_layers(model, False) + _linear_layers(model, True)
        owner = {id(p): i for i, (_, m) in enumerate(self.layers) for p in m.parameters()}
        extra = len(self.layers)
        self.grad_names = [name for name, _ in self.layers] + ["actor.log_std"]
        self._segments: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}
        for which, params in (("policy", model.policy_parameters()), ("value", model.value_parameters())):
            params = [p for p in params if p.requires_grad]
            if params:
                sizes = np.array([p.numel() for p in params])
                starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
                self._segments[which] = (starts, np.array([owner.get(id(p), extra) for p in params]), int(sizes.sum()))

    # ------------------------------------------------------------------ per iteration
    def on_rollout_end(self, runner: "Runner", rollout: "Rollout") -> None:
        if self.agent is not None and rollout.agent != self.agent:
            return
        self._global_step = runner.global_step
        n = self.probe_spec
        if self.probe is None and isinstance(n, int) and not isinstance(n, bool) and n > 0:
            obs = rollout.obs.reshape(-1, rollout.obs.shape[-1])
            idx = torch.randperm(obs.shape[0], generator=self.generator)[:n].sort().values
            self.probe = obs[idx].clone()

    def on_iteration_end(self, runner: "Runner", stats: dict[str, float]) -> None:
        self.flush()
        self._iteration = runner.iteration

    def on_training_end(self, runner: "Runner") -> None:
        self.flush()
        self.write_meta()

    # ------------------------------------------------------------------ per optimiser step
    def _labels(self, obs: Tensor) -> Tensor | None:
        if self.reference is None:
            return None
        y = torch.as_tensor(self.reference(obs))
        return y.reshape(obs.shape[0], -1) if torch.is_floating_point(y) else y.reshape(obs.shape[0], *y.shape[1:])

    def variables(self, model: "ActorCritic", obs: Tensor) -> tuple[dict[str, Tensor], Tensor | None]:
        """X, h1 … hL, Yhat (and c1 … cL, V), and the labels, for raw observations ``obs``."""
        with torch.no_grad():
            hs = model.actor_activations(obs)
            v: dict[str, Tensor] = {"X": obs}
            for i, h in enumerate(hs, 1):
                v[f"h{i}"] = h
            v["Yhat"] = model.actor_head(hs[-1]) if hs else model.actor_head(obs)
            if self.critic:
                cs = model.critic_activations(obs)
                for i, c in enumerate(cs, 1):
                    v[f"c{i}"] = c
                v["V"] = model.critic_head(cs[-1] if cs else obs)
            labels = self._labels(obs)
            if labels is not None and (self.estimator != "mixed" or not self.label_discrete):
                v["Y"] = labels.to(F64).reshape(obs.shape[0], -1)  # a variable like any other
        return v, labels

    def on_optimizer_step(self, event: OptimizerStep) -> None:
        if self.agent is not None and event.agent != self.agent:
            return
        t0 = time.perf_counter()
        model = event.model
        self._setup(model)
        if event.which == "value":
            if self._acc is not None:
                self._finish_epoch(last_epoch=True)  # the policy epochs of this update are over
            self._value_step(event)
            self.seconds += time.perf_counter() - t0
            return
        acc = self._acc
        if acc is not None and (event.epoch != acc["epoch"] or event.index == 0):
            self._finish_epoch()  # an epoch that ended early (or an unknown length)
            acc = None
        if acc is None:
            acc = self._acc = self._new_acc(event)
        obs = event.minibatch.obs
        if event.which == "natural" and obs.shape[0] > 256:  # the whole batch: a subsample
            obs = obs[torch.randperm(obs.shape[0], generator=self.generator)[:256].sort().values]
        obs = obs.reshape(obs.shape[0], -1)
        if obs.shape[0] > self.k:
            v, labels = self.variables(model, obs)
            # the shuffle-test null: on the first minibatch of each update (its cost is ~15 steps')
            res = self.measure(v, labels, null=self.null if acc["steps"] == 0 and event.epoch == 0 else 0)
            acc["mi"] = res["values"] if acc["mi"] is None else acc["mi"] + res["values"]
            if res["null"]:
                acc["null"] = res["null"]
            if "label_ceiling" in res:
                acc["label_ceiling"].append(res["label_ceiling"])
            for name, c in res.get("patterns", {}).items():
                acc["patterns"].setdefault(name, []).append(c)
            acc["n"].append(res["n"])
            acc["mi_steps"] += 1
        acc["steps"] += 1
        s = event.stats
        st = acc["stats"]
        for key in ("policy", "value", "entropy", "approx_kl", "clipfrac", "grad_norm"):
            if key in s:  # 0-d tensors of this step (detached by the updater); stacked once per epoch
                st[key].append(s[key]) if key in st else st.__setitem__(key, [s[key]])
        if event.gradients is not None:
            acc["grads"].append(self._grad_norms(event.gradients))
        self.steps_measured += 1
        if acc["steps_per_epoch"] is not None and acc["steps"] >= acc["steps_per_epoch"]:
            self._finish_epoch()  # the epoch's last step: weights and probe are this epoch's
        self.seconds += time.perf_counter() - t0

    def _new_acc(self, event: OptimizerStep) -> dict[str, Any]:
        """A new epoch's accumulator, with the update's layout as the event states it.

        Policy, natural and supervised (imitation) steps carry the layout their update steps by, so
        an epoch's row closes at its last step (weights and probe of that epoch).
        """
        spe = epochs = None
        if event.which in ("policy", "natural", "supervised"):
            spe, epochs = event.steps_per_epoch, event.epochs
        return {"epoch": event.epoch, "steps": 0, "mi_steps": 0, "steps_per_epoch": spe, "epochs": epochs, "model": event.model,
                "mi": None, "null": {}, "label_ceiling": [], "patterns": {}, "n": [],
                "stats": {}, "grads": []}

    def _grad_norms(self, grads: dict[str, Tensor]) -> np.ndarray:
        """Per-layer L2 norms of the flat gradients (copies handed to gradient-wanting callbacks)."""
        sq = np.zeros(len(self.grad_names))
        found = False
        for which, g in grads.items():  # shared with other callbacks: never modified
            seg = self._segments.get(which)
            if seg is not None and seg[2] == g.numel():
                a = g.detach().cpu().numpy()
                np.add.at(sq, seg[1], np.add.reduceat(a * a, seg[0], dtype=np.float64))
                found = True
        return np.sqrt(sq) if found else np.full(len(self.grad_names), math.nan)

    def _value_step(self, event: OptimizerStep) -> None:
        """A step of the separate value optimiser: its loss and critic gradients join the last row."""
        target = self._pending[-1] if self._pending else None
        if target is None:
            return
        vs = target.setdefault("_value_steps", [])
        g = self._grad_norms(event.gradients) if event.gradients is not None else None
        vs.append((float(event.stats["value"]) if "value" in event.stats else math.nan, g))

    # ------------------------------------------------------------------ rows
    def _finish_epoch(self, last_epoch: bool = False) -> None:
        acc, self._acc = self._acc, None
        if acc is None:
            return
        last_epoch = last_epoch or (acc["epochs"] is not None and acc["epoch"] >= acc["epochs"] - 1)
        t0 = time.perf_counter()
        model = acc["model"]
        steps = max(1, acc["mi_steps"])
        n = int(round(sum(acc["n"]) / len(acc["n"]))) if acc["n"] else 0
        row: dict[str, Any] = {
            "iteration": self._iteration, "epoch": acc["epoch"], "global_epoch": self._global_epoch,
            "global_step": self._global_step if self._global_step is not None else "",
            "optimizer_steps": acc["steps"], "N": n, "N_min": min(acc["n"]) if acc["n"] else 0, "k": self.k,
            "estimator": self.estimator, "label_estimator": self.label_estimator, "zscore": int(self.zscore),
            "ceiling": self._ceiling(n),
            "label_ceiling": float(sum(acc["label_ceiling"]) / len(acc["label_ceiling"])) if acc["label_ceiling"] else math.nan,
        }
        mi = (acc["mi"] / steps).tolist() if acc["mi"] is not None else [math.nan] * len(self.pairs)
        for (a, b), x in zip(self.pairs, mi):
            row[f"mi_{pair_key(a, b)}"] = x
        for a, b in self.pairs:
            lo, hi = acc["null"].get((a, b), (math.nan, math.nan))
            row[f"null_lo_{pair_key(a, b)}"], row[f"null_hi_{pair_key(a, b)}"] = lo, hi
        for name, cs in sorted(acc["patterns"].items()):
            row[f"patterns_{name}"] = sum(cs) / len(cs)
        for key, col in (("policy", "loss_policy"), ("value", "loss_value"), ("entropy", "entropy"),
                         ("approx_kl", "approx_kl"), ("clipfrac", "clipfrac"), ("grad_norm", "grad_norm")):
            xs = acc["stats"].get(key)
            row[col] = float(torch.stack([x.detach().reshape(()).to(F64) for x in xs]).mean()) if xs else math.nan
        g = np.mean(acc["grads"], 0).tolist() if acc["grads"] else [math.nan] * len(self.grad_names)
        for name, x in zip(self.grad_names, g):
            if name == "actor.log_std" and not isinstance(getattr(model, "log_std", None), nn.Parameter):
                continue
            row[f"grad_{name}"] = x
        with torch.no_grad():
            for name, m in self.layers:
                row[f"weight_{name}"] = float(m.weight.abs().mean())
        self._pending_model = model
        self._probe_columns(row, model, last_epoch)
        ts = self.test_stage.last if self.test_stage is not None else None
        row["test_return"] = ts.mean_return if ts is not None else math.nan
        row["recorder_s"] = self.seconds + (time.perf_counter() - t0)  # cumulative, approximately
        self._pending.append(row)
        self._global_epoch += 1

    def _ceiling(self, n: int) -> float:
        if n <= self.k:
            return math.nan
        return math.log2(n) if self.estimator == "binning" else ksg_ceiling_bits(n, self.k)

    def _probe_columns(self, row: dict[str, Any], model: "ActorCritic", last_epoch: bool) -> None:
        probe, every = self.probe, self.probe_every
        due = probe is not None and (last_epoch if every is None else (self._global_epoch + 1) % every == 0)
        row["probe_N"] = int(probe.shape[0]) if probe is not None else 0
        row["probe_ceiling"] = self._ceiling(int(probe.shape[0])) if probe is not None else math.nan
        row["probe_label_ceiling"] = math.nan
        for a, b in self.pairs:
            row[f"probe_mi_{pair_key(a, b)}"] = math.nan
        if due:
            self._measure_probe(row, model)

    def _measure_probe(self, row: dict[str, Any], model: "ActorCritic") -> None:
        assert self.probe is not None
        t0 = time.perf_counter()
        v, labels = self.variables(model, self.probe)
        res = self.measure(v, labels, null=0)
        row["probe_label_ceiling"] = float(res.get("label_ceiling", math.nan))
        for (a, b), x in zip(self.pairs, res["values"].tolist()):
            row[f"probe_mi_{pair_key(a, b)}"] = x
        row["_probed"] = True
        self.probe_seconds += time.perf_counter() - t0

    def flush(self) -> None:
        """Close the epoch in progress and write the rows of this iteration (to the CSV, when set)."""
        t0 = time.perf_counter()
        try:
            self._flush()
        finally:
            self.seconds += time.perf_counter() - t0

    def _flush(self) -> None:
        if self._acc is not None:
            self._finish_epoch(last_epoch=True)  # the update ended (early, or of unknown length)
        if self._pending and self.probe is not None and self.probe_every is None \
                and not any(r.get("_probed") for r in self._pending):
            last = self._pending[-1]  # an update stopped early after a complete epoch: probe its last row
            self._measure_probe(last, self._pending_model)
        for row in self._pending:
            row.pop("_probed", None)
            vs = row.pop("_value_steps", None)
            if vs:  # a separate value optimiser ran after the policy epochs of this update
                row["loss_value"] = sum(x for x, _ in vs) / len(vs)
                gs = [g for _, g in vs if g is not None]
                if gs:
                    mean = np.mean(gs, 0).tolist()
                    for name, x in zip(self.grad_names, mean):
                        if name.startswith("critic"):
                            row[f"grad_{name}"] = x
        if self._pending:
            self.rows.extend(self._pending)
            if self.path is not None:
                self._write(self._pending)
            self._pending = []

    def _write(self, rows: list[dict[str, Any]]) -> None:
        assert self.path is not None
        if self.columns is None:
            self.columns = list(rows[0].keys())
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "w", newline="") as f:
                csv.writer(f).writerow(self.columns)
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore", restval="")
            for r in rows:
                w.writerow({c: _fmt(r.get(c, "")) for c in self.columns})

    # ------------------------------------------------------------------ checkpoints (the callback-state protocol)
    def state_dict(self) -> dict[str, Any]:
        """What a resumed run needs to go on exactly as an uninterrupted one: the generator, the probe
        set, the epoch counter, the rows so far (their count when a CSV holds them), and the options
        (``config``: how ``reciperl resume`` rebuilds the recorder; ``reference`` None there when it was
        a Python object, which only its caller can pass again).

        It first closes the iteration's rows (:meth:`flush`), as the recorder's own ``on_iteration_end``
        would next, with the same weights: the runner checkpoints an iteration before the user's
        callbacks see its end, and the checkpoint must count that iteration's rows.
        """
        self.flush()
        ref = self.reference_spec
        config = {"reference": ref if ref is None or isinstance(ref, str) else None,
                  "reference_object": not (ref is None or isinstance(ref, str)), "estimator": self.estimator,
                  "k": self.k, "zscore": self.zscore, "critic": self.critic, "null": self.null,
                  "probe": self.probe_spec if isinstance(self.probe_spec, int) else None, "probe_every": self.probe_every,
                  "path": self.path.name if self.path is not None else None, "seed": self.seed, "noise": self.noise,
                  "env_id": self.env_id, "agent": self.agent}
        return {"config": config, "generator": self.generator.get_state(),
                "probe": self.probe.clone() if self.probe is not None else None, "global_epoch": self._global_epoch,
                "rows_written": len(self.rows), "columns": list(self.columns) if self.columns is not None else None,
                "rows": [dict(r) for r in self.rows] if self.path is None else None,
                "seconds": self.seconds, "probe_seconds": self.probe_seconds, "steps_measured": self.steps_measured}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; with a CSV, the file is cut back to the rows the checkpoint counts
        (an interrupted run may have written later ones) and they are read back as :attr:`rows`."""
        self.generator.set_state(state["generator"])
        self.probe = state["probe"]
        self._global_epoch = int(state["global_epoch"])
        self.seconds, self.probe_seconds = float(state["seconds"]), float(state["probe_seconds"])
        self.steps_measured = int(state["steps_measured"])
        self.columns = list(state["columns"]) if state["columns"] is not None else None
        self._pending, self._acc = [], None
        n = int(state["rows_written"])
        if state.get("rows") is not None:
            self.rows = [dict(r) for r in state["rows"]][:n]
        elif self.path is not None and self.columns is not None:
            self.rows = _resume_csv(self.path, self.columns, n)
        else:
            self.rows = []

    def to_csv(self, path: str | Path) -> Path:
        """Write every row recorded so far to ``path``."""
        self.flush()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        cols = list(self.rows[0].keys()) if self.rows else []
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore", restval="")
            w.writeheader()
            for r in self.rows:
                w.writerow({c: _fmt(r.get(c, "")) for c in cols})
        return path

    def meta(self) -> dict[str, Any]:
        """What the table's columns mean: pairs, estimators, N, k, ceilings, probe, cost."""
        pairs = getattr(self, "pairs", [])
        label_pairs = getattr(self, "measure", None).label_pairs if getattr(self, "measure", None) else []
        return {
            "pairs": [{"a": a, "b": b, "column": f"mi_{pair_key(a, b)}",
                       "estimator": ("mixed (Ross)" if (a, b) in label_pairs else
                                     ("binning" if self.estimator == "binning" else "ksg"))} for a, b in pairs],
            "estimator": self.estimator, "label_estimator": getattr(self, "label_estimator", ""),
            "k": self.k, "zscore": self.zscore, "noise": self.noise, "null_permutations": self.null,
            "null_quantiles": [0.05, 0.95], "saturation_fraction": SATURATION_FRACTION,
            "reference": self.reference_name, "env_id": self.env_id,
            "probe_N": int(self.probe.shape[0]) if self.probe is not None else 0,
            "probe_every_epochs": self.probe_every, "layers": [n for n, _ in getattr(self, "layers", [])],
            "recorder_seconds": self.seconds, "probe_seconds": self.probe_seconds,
            "optimizer_steps_measured": self.steps_measured,
            "ms_per_step": 1e3 * (self.seconds - self.probe_seconds) / max(1, self.steps_measured),
        }

    def write_meta(self, path: str | Path | None = None) -> Path | None:
        if path is None:
            if self.path is None:
                return None
            path = self.path.with_suffix(".json")
        path = Path(path)
        write_atomic(path, json.dumps(self.meta(), indent=2).encode(), what="recorder metadata")
        return path


def _resume_csv(path: Path, columns: list[str], n: int) -> list[dict[str, Any]]:
    """The first ``n`` rows of a recorder CSV (numbers as floats, empty cells as NaN), the file cut back to them."""
    try:
        with open(path, newline="") as f:
            lines = list(csv.reader(f))
    except OSError as e:
        raise ValueError(f"{path} cannot be read ({e}); the checkpoint counts {n} Information Plane rows in it") from None
    if not lines or lines[0] != columns or len(lines) - 1 < n:
        raise ValueError(f"{path} holds {max(0, len(lines) - 1)} rows of other columns or fewer than the {n} the checkpoint "
                         "counts; it was changed by hand (restore it, or start the run again)")
    if len(lines) - 1 > n:  # rows an interrupted run wrote after its last checkpoint: they are recorded again
        import io

        buf = io.StringIO(newline="")
        csv.writer(buf).writerows(lines[: n + 1])
        write_atomic(path, buf.getvalue().encode(), what="Information Plane table")

    def value(x: str) -> Any:
        if x == "":
            return math.nan
        try:
            return float(x)
        except ValueError:
            return x

    return [{c: value(x) for c, x in zip(columns, line)} for line in lines[1: n + 1]]


def _fmt(x: Any) -> Any:
    if isinstance(x, float):
        return "" if math.isnan(x) else f"{x:.6g}"
    return x


__all__ = ["ESTIMATORS", "InformationPlaneRecorder", "information_pairs", "ksg_ceiling_bits", "pair_key",
           "ross_from_distances"]
