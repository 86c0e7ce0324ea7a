"""Continuous-vs-discrete MI (Ross) and discrete entropy."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from reciperl.analysis import (
    DegenerateInputWarning,
    MIEstimate,
    entropy_discrete,
    mi,
    mi_mixed,
)

F64 = torch.float64




def layer_and_label(n: int, seed: int, rank: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    """A 32-dim Gaussian "layer" of a 4-dim input (like h1 of a CartPole policy) and a linear label."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, rank, generator=g, dtype=F64) @ torch.randn(rank, 32, generator=g, dtype=F64)
    label = (x @ torch.randn(32, generator=g, dtype=F64) > 0).long()
    return x, label


def ross_reference(c: np.ndarray, d: np.ndarray, k: int) -> float:
    """scikit-learn's ``_compute_mi_cd`` (1-D c) written out with numpy, without its clamp at 0."""
    from scipy.special import digamma

    n = len(c)
    radius, label_counts, k_all = np.empty(n), np.empty(n), np.empty(n)
    for label in np.unique(d):
        mask = d == label
        count = mask.sum()
        if count > 1:
            kk = min(k, count - 1)
            dist = np.abs(c[mask][:, None] - c[mask][None, :])
            r = np.sort(dist, axis=1)[:, kk]  # column 0 is self
            radius[mask] = np.nextafter(r, 0)
            k_all[mask] = kk
        label_counts[mask] = count
    keep = label_counts > 1
    c, radius = c[keep], radius[keep]
    m_all = (np.abs(c[:, None] - c[None, :]) <= radius[:, None]).sum(1)  # self included
    return float(digamma(keep.sum()) + np.mean(digamma(k_all[keep])) - np.mean(digamma(label_counts[keep]))
                 - np.mean(digamma(m_all)))


def test_linear_label_of_a_layer_is_about_one_bit() -> None:
    x, label = layer_and_label(1000, 0)
    h = entropy_discrete(label)
    assert h == pytest.approx(1.0, abs=0.01)
    est = mi_mixed(x, label, estimate=True)
    assert isinstance(est, MIEstimate) and est.n == 1000
    assert 0.7 < est.value <= est.ceiling and est.ceiling == pytest.approx(h, abs=0.02)
    # plain KSG on the same pair: flagged, with a warning that points here
    with pytest.warns(DegenerateInputWarning, match="mi_mixed"):
        plain = mi(x, label, estimate=True)
    assert "discrete_y" in plain.flags


def test_plain_ksg_depends_on_label_encoding_mixed_does_not() -> None:
    # KSG measures distances in label space: labels {0, 1e-4} sit closer than the x-neighbourhoods, so
    # every neighbourhood spans both classes and the estimate collapses; Ross's estimator only uses the
    # label to select neighbours.
    g = torch.Generator().manual_seed(1)
    x = torch.randn(500, generator=g, dtype=F64)
    label = (x > 0).to(F64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateInputWarning)
        wide = mi(x, label, zscore=False)
        narrow = mi(x, 1e-4 * label, zscore=False)
    assert wide > 0.9 and abs(narrow) < 0.05
    assert mi_mixed(x, label) == mi_mixed(x, 1e-4 * label) == mi_mixed(x, label.long() * 7 - 3)
    assert mi_mixed(x, label) > 0.9


def test_full_rank_32_dims_collapses_plain_ksg() -> None:
    # A documented artefact: with 32 independent dimensions the joint ε mostly exceeds the label gap,
    # n_y = N and plain KSG falls towards 0. Ross's estimator is biased low there too (the true value
    # is 1 bit), but keeps a clear signal.
    g = torch.Generator().manual_seed(0)
    x = torch.randn(500, 32, generator=g, dtype=F64)
    label = (x @ torch.randn(32, generator=g, dtype=F64) > 0).long()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateInputWarning)
        plain = mi(x, label)
    mixed = mi_mixed(x, label)
    assert plain < 0.1 and mixed > plain + 0.15


def test_matches_scikit_learn_convention() -> None:
    pytest.importorskip("scipy")
    g = torch.Generator().manual_seed(3)
    c = torch.randn(300, generator=g, dtype=F64)
    d = torch.bucketize(c + torch.randn(300, generator=g, dtype=F64), torch.tensor([-1.0, 0.0, 1.0], dtype=F64))
    d[0] = 17  # a label with a single sample: dropped
    d[1:3] = 9  # a label with two samples: k clipped to 1
    est = mi_mixed(c, d, k=3, base=math.e, noise=0, estimate=True)
    assert est.value == pytest.approx(ross_reference(c.numpy(), d.numpy(), 3), abs=1e-12)
    assert est.n == 299 and {"dropped_singletons", "k_clipped"} <= set(est.flags)


def test_null_interval_and_rng() -> None:
    x, label = layer_and_label(300, 4)
    state = torch.random.get_rng_state()
    dep = mi_mixed(x, label, null=20)
    shuffled = label[torch.randperm(300, generator=torch.Generator().manual_seed(5))]
    ind = mi_mixed(x, shuffled, null=20)
    assert torch.equal(torch.random.get_rng_state(), state)
    assert dep.null is not None and dep.significant and dep.value > 0.5
    assert ind.null is not None and ind.null[0] < 0.02 and ind.null[1] > -0.02 and not ind.significant


def test_degenerate_inputs() -> None:
    x = torch.randn(50, generator=torch.Generator().manual_seed(6), dtype=F64)
    est = mi_mixed(x, np.zeros(50, dtype=int), estimate=True)
    assert est.value == 0.0 and "constant_labels" in est.flags
    est = mi_mixed(np.ones(50), (x > 0).long(), estimate=True)
    assert est.value == 0.0 and "constant_x" in est.flags
    with pytest.raises(ValueError, match="look continuous"):
        mi_mixed(x, x)


def test_entropy_discrete() -> None:
    assert entropy_discrete([0, 0, 1, 1]) == pytest.approx(1.0)
    assert entropy_discrete(np.array([3.5, -1.0, 2.0, 7.0])) == pytest.approx(2.0)
    assert entropy_discrete(torch.tensor([[0, 1], [0, 1], [1, 0], [1, 1]])) == pytest.approx(1.5)
    assert entropy_discrete([5, 5, 5]) == 0.0
    assert entropy_discrete([0, 1], base=math.e) == pytest.approx(math.log(2))


def test_batch_mixed_many_equals_one_call_per_batch() -> None:
    from reciperl.analysis.mixed import BatchMixed

    g = torch.Generator().manual_seed(2)
    batches = []
    for i in range(5):
        x = torch.randn(64, 4, generator=g, dtype=torch.float64) * torch.tensor([0.5, 1.0, 0.05, 1.5], dtype=torch.float64)
        h = torch.tanh(x @ torch.randn(4, 8, generator=g, dtype=torch.float64))
        labels = (x[:, 2] > 0).long()
        if i == 3:
            labels = torch.zeros(64, dtype=torch.long)  # one label: no information
        if i == 4:
            labels[0], labels[1:] = 1, 0  # a label seen once: mi_mixed itself
        batches.append(({"X": x, "h": h}, labels))
    pairs = [("X", "h"), ("X", "Y"), ("h", "Y")]
    for zscore in (False, True):
        engine = BatchMixed(["X", "h"], pairs, label="Y", zscore=zscore)
        stacked = engine.many(batches, torch.Generator().manual_seed(9))
        gen = torch.Generator().manual_seed(9)
        # the same noise stream: the stack draws every batch's noise first, one call per batch draws
        # each batch's noise before its estimate; with continuous data the counts do not depend on it
        for i, (v, labels) in enumerate(batches):
            one = engine(v, labels, gen)
            np.testing.assert_allclose(stacked["values"][i], one["values"], atol=1e-12, rtol=0)
            assert stacked["label_ceiling"][i] == pytest.approx(one["label_ceiling"], abs=1e-12)
    assert stacked["label_ceiling"][3] == 0.0 and stacked["values"][3][1] == 0.0
