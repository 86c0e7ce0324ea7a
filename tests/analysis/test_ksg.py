"""KSG estimators: known answers, the reported artefacts, the batched path and the own generator."""

from __future__ import annotations

import math
import sys
import warnings

import numpy as np
import pytest
import torch

from reciperl.analysis import MIEstimate, conditional_mi, entropy, mi, mi_pairs
from reciperl.analysis.estimate import finish_flags
from reciperl.analysis.ksg import _pick_method, knn_counts

F64 = torch.float64




try:
    import scipy.spatial  # noqa: F401
    HAVE_SCIPY = True
except ImportError:
    HAVE_SCIPY = False


def gaussian_pair(n: int, rho: float, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(n, 2, generator=g, dtype=F64)
    return z[:, 0], rho * z[:, 0] + math.sqrt(1 - rho**2) * z[:, 1]


def ceiling_bits(n: int, k: int) -> float:
    # ψ(N) − ψ(k+1) = Σ_{j=k+1}^{N−1} 1/j exactly (ψ(n+1) = ψ(n) + 1/n)
    return sum(1.0 / j for j in range(k + 1, n)) / math.log(2)


def test_correlated_gaussian_known_answer() -> None:
    rho = 0.8
    truth = -0.5 * math.log2(1 - rho**2)
    assert truth == pytest.approx(0.737, abs=5e-4)
    values = [mi(*gaussian_pair(2000, rho, seed)) for seed in range(3)]
    assert abs(np.mean(values) - truth) < 0.05
    assert all(abs(v - truth) < 0.07 for v in values)


def npeet_data(case: int) -> tuple[np.ndarray, np.ndarray]:
    """The data of the NPEET reference values below (columns on unequal scales, raw values)."""
    rng = np.random.default_rng(case)
    if case == 0:  # 2-d against 3-d
        x = rng.standard_normal((200, 2)) * np.array([1.0, 0.05])
        y = np.c_[x[:, 0] + 0.5 * rng.standard_normal(200), 0.4 * x[:, 1] / 0.05 + rng.standard_normal(200) * 0.3,
                  2.0 * rng.standard_normal(200)]
        return x, y
    if case == 1:  # CartPole-like 4-d states against a tanh layer of 32, N = 64 (the Information Plane)
        x = rng.standard_normal((64, 4)) * np.array([0.5, 0.3, 0.05, 0.4])
        w = rng.standard_normal((4, 32)) * 2.0
        return x, np.tanh(x @ w + 0.1 * rng.standard_normal(32))
    if case == 2:  # 1-d against 1-d on scales 1e-3 and 1: the raw-scale collapse
        x = 1e-3 * rng.standard_normal(500)
        return x, np.sin(1e3 * x) + 0.2 * rng.standard_normal(500)
    x, h = npeet_data(1)  # case 3: the tanh layer against a binary label, given to KSG as 0/1 values
    return h, (x[:, 2] > 0).astype(float)


#: ``npeet.entropy_estimators.mi(x, y)`` and ``mi(x, y, k=5)`` on :func:`npeet_data`, after
#: ``np.random.seed(0)``: NPEET (github.com/gregversteeg/NPEET, commit 8b0d948, MIT licence, by Greg
#: Ver Steeg) run with scikit-learn 1.9.1, numpy 2.4.6, scipy 1.17.1. Its ``mi`` adds
#: ``1e-10 * np.random.random_sample`` to x, then to y, and returns bits (base 2).
NPEET_MI = {0: (0.9178457901589346, 0.8386097836888663), 1: (0.883948276164754, 0.47456105209348737),
            2: (0.047689916552324955, 0.0086647588970243), 3: (0.08750637925583733, 0.1225496099318232)}


def test_default_is_npeet_mi_on_raw_values() -> None:
    for case, (k3, k5) in NPEET_MI.items():
        x, y = npeet_data(case)
        x2, y2 = x.reshape(len(x), -1), y.reshape(len(y), -1)
        # NPEET's own noise (np.random.seed(0): x's block, then y's), then no noise of ours: the same number
        rs = np.random.RandomState(0)
        xn, yn = x2 + 1e-10 * rs.random_sample(x2.shape), y2 + 1e-10 * rs.random_sample(y2.shape)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # case 3: the label looks discrete (it is)
            assert mi(xn, yn, noise=0) == pytest.approx(k3, abs=1e-12), case
            assert mi_pairs({"x": xn, "y": yn}, [("x", "y")], noise=0)[("x", "y")] == pytest.approx(k3, abs=1e-12), case
            if HAVE_SCIPY:
                assert mi(xn, yn, noise=0, method="kdtree") == pytest.approx(k3, abs=1e-12), case
            if case < 3:
                # continuous data: the value does not depend on which 1e-10 noise is drawn, so the
                # defaults (our own generator's noise) give NPEET's numbers, for k = 3 and k = 5
                assert mi(x, y) == pytest.approx(k3, abs=1e-12) and mi(x, y, k=5) == pytest.approx(k5, abs=1e-12), case
            else:
                # a 0/1 label: cross-class joint distances are 1 ± 1e-10, so the noise decides counts
                # (the artefact that the mixed estimator avoids); another noise draw, another number
                assert abs(mi(x, y) - k3) > 1e-3


def test_unequal_scales_change_the_raw_estimate_not_the_z_scored_one() -> None:
    rho = 0.8
    truth = -0.5 * math.log2(1 - rho**2)
    x, y = gaussian_pair(2000, rho, 0)
    assert abs(mi(x, 10 * y) - truth) < 0.07  # the joint max-norm: y's scale sets ε, still close here
    assert mi(x, 100 * y) < truth - 0.05  # ... but biased low once one scale dominates
    assert mi(x, 100 * y, zscore=True) == pytest.approx(mi(x, y, zscore=True), abs=1e-9)


def test_independent_is_near_zero() -> None:
    x, _ = gaussian_pair(1000, 0.0, 10)
    _, y = gaussian_pair(1000, 0.0, 11)
    assert abs(mi(x, y)) < 0.05


def test_identity_saturates_at_ceiling() -> None:
    x = torch.randn(64, generator=torch.Generator().manual_seed(0), dtype=F64)
    est = mi(x, x, estimate=True)
    assert isinstance(est, MIEstimate) and (est.n, est.k, est.base) == (64, 3, 2)
    exact = ceiling_bits(64, 3)
    assert round(exact, 2) == 4.18
    assert est.ceiling == pytest.approx(exact, abs=1e-12)
    # the independent noise puts the k-th neighbour inside exactly one of the two marginal radii
    assert est.value == pytest.approx(exact, abs=1e-6)
    assert "saturated" in est.flags and float(est) == est.value
    # y = f(x) with f affine: z-scoring makes y ≡ ±x, so it saturates just the same; on the raw
    # scale the max-norm is not affine-invariant and the estimate is lower
    assert mi(x, 1 - 2 * x, zscore=True) == pytest.approx(exact, abs=1e-6)
    assert mi(x, 1 - 2 * x) < exact - 0.5


def test_zscore_gives_scale_invariance() -> None:
    x, y = gaussian_pair(500, 0.6, 1)
    assert mi(1000 * x, y, zscore=True) == pytest.approx(mi(x, y, zscore=True), abs=1e-9)
    assert mi(1e-6 * x - 5, y, zscore=True) == pytest.approx(mi(x, y, zscore=True), abs=1e-9)


def test_scale_mismatch_collapses_without_zscore() -> None:
    # Reset-like CartPole states (|s| <= 0.05) against a tanh layer spread over (−1, 1): unnormalised,
    # the joint neighbourhoods are set by the layer alone (n_h = k, n_x = N), so I = 0 exactly.
    g = torch.Generator().manual_seed(3)
    x = (torch.rand(64, 4, generator=g, dtype=F64) - 0.5) * 0.1
    h = torch.tanh(x @ (10 * torch.randn(4, 32, generator=g, dtype=F64)) + torch.randn(32, generator=g, dtype=F64))
    assert abs(mi(x, h)) < 1e-12  # the default, NPEET's raw values
    assert mi(x, h, zscore=True) > 1.5


def test_strict_radius_uses_nextafter() -> None:
    # Integer grid with spacing 100: every k=1 neighbour is at distance exactly ε = 100, which must be
    # excluded from n_x. ε − 1e-15 rounds back to ε here, so that radius would count it.
    assert 100.0 - 1e-15 == 100.0
    n = 10
    x = 100.0 * torch.arange(n, dtype=F64)
    expected = (sum(1.0 / j for j in range(1, n))) / math.log(2)  # ψ(N) − ψ(1): n_x = n_y = 1 (self)
    for method in ("torch", "kdtree") if HAVE_SCIPY else ("torch",):
        assert mi(x, x, k=1, zscore=False, noise=0, method=method) == pytest.approx(expected, abs=1e-12)


def test_mi_pairs_matches_mi() -> None:
    g = torch.Generator().manual_seed(5)
    x = torch.randn(64, 4, generator=g)
    h1 = torch.tanh(x @ torch.randn(4, 32, generator=g))
    h2 = torch.tanh(h1 @ torch.randn(32, 32, generator=g) / 4)
    logits = h2 @ torch.randn(32, 2, generator=g)
    variables = {"X": x, "h1": h1, "h2": h2, "Yhat": logits}
    names = list(variables)
    pairs = [(a, b) for i, a in enumerate(names[:3]) for b in names[i + 1:]]
    # noise=0 on continuous data without ties: identical numbers for every pair
    batched = mi_pairs(variables, pairs, noise=0)
    for a, b in pairs:
        assert batched[(a, b)] == pytest.approx(mi(variables[a], variables[b], noise=0), abs=1e-12)
    # with noise: the first two variables draw their noise exactly as mi draws x's then y's
    first = mi_pairs({"X": x, "h1": h1}, [("X", "h1")], generator=torch.Generator().manual_seed(7))
    assert first[("X", "h1")] == pytest.approx(mi(x, h1, generator=torch.Generator().manual_seed(7)), abs=1e-12)
    # default generator: deterministic, and a constant variable gives 0
    variables["c"] = torch.ones(64)
    again = mi_pairs(variables, pairs + [("X", "c")])
    assert again == mi_pairs(variables, pairs + [("X", "c")]) and again[("X", "c")] == 0.0


def test_own_generator_leaves_global_rng_alone() -> None:
    x, y = gaussian_pair(200, 0.5, 2)
    state = torch.random.get_rng_state()
    mi(x, y, null=5)
    mi(x, y, generator=torch.Generator().manual_seed(1), estimate=True)
    mi_pairs({"x": x, "y": y}, [("x", "y")])
    conditional_mi(x, y, x + y)
    entropy(x)
    assert torch.equal(torch.random.get_rng_state(), state)
    assert mi(x, y) == mi(x, y)  # fresh generator seeded 0 per call


def test_shuffle_null_interval() -> None:
    x, y = gaussian_pair(300, 0.8, 3)
    _, indep = gaussian_pair(300, 0.0, 4)
    dep = mi(x, y, null=30)
    assert isinstance(dep, MIEstimate) and dep.null is not None
    assert dep.null[1] < 0.2 < dep.value and dep.significant
    ind = mi(x, indep, null=30)
    assert ind.null is not None and ind.null[0] < 0 < ind.null[1]
    assert ind.null[0] - 0.05 < ind.value < ind.null[1] + 0.05


def test_constant_and_discrete_inputs_are_flagged() -> None:
    x, _ = gaussian_pair(100, 0.0, 6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a constant variable is flagged, not warned about
        est = mi(x, np.full(100, 3.0), estimate=True)
    assert est.value == 0.0 and "constant_y" in est.flags
    with pytest.warns(UserWarning, match="mi_mixed"):
        est = mi((x > 0).to(F64), x, estimate=True)
    assert "discrete_x" in est.flags
    assert finish_flags(-0.01, 4.0, ["discrete_y"]) == ("discrete_y", "negative")


def test_input_handling() -> None:
    x, y = gaussian_pair(300, 0.7, 7)
    assert mi(x.numpy(), y.numpy()) == mi(x[:, None], y)  # numpy accepted; 1-D is a column
    assert mi(x.float(), y.float()) == pytest.approx(mi(x, y), abs=1e-6)
    with pytest.raises(ValueError, match="same number"):
        mi(x, y[:-1])
    with pytest.raises(ValueError, match="k must"):
        mi(x[:3], y[:3], k=3)


def test_chunked_and_kdtree_paths_agree() -> None:
    g = torch.Generator().manual_seed(8)
    x, y = torch.randn(700, 3, generator=g, dtype=F64), torch.randn(700, 2, generator=g, dtype=F64)
    y = y + x[:, :2]
    eps_full, counts_full = knn_counts([x, y], [(0,), (1,)], 3, "torch")
    eps_chunk, counts_chunk = knn_counts([x, y], [(0,), (1,)], 3, "torch", chunk_elems=700 * 37)
    assert torch.equal(eps_full, eps_chunk) and all(torch.equal(a, b) for a, b in zip(counts_full, counts_chunk))
    if HAVE_SCIPY:
        assert mi(x, y, method="kdtree") == pytest.approx(mi(x, y, method="torch"), abs=1e-12)
        assert _pick_method("auto", 5000, 2) == "kdtree"
    assert _pick_method("auto", 500, 2) == "torch" and _pick_method("auto", 5000, 64) == "torch"


def test_kdtree_without_scipy(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "scipy.spatial", None)  # import now raises ImportError
    with pytest.raises(ImportError, match="pip install scipy"):
        mi(np.arange(10.0), np.arange(10.0), method="kdtree")
    assert _pick_method("auto", 10**6, 2) == "torch"


def test_conditional_mi() -> None:
    g = torch.Generator().manual_seed(9)
    z = torch.randn(800, generator=g, dtype=F64)
    x = z + 0.5 * torch.randn(800, generator=g, dtype=F64)
    y = z + 0.5 * torch.randn(800, generator=g, dtype=F64)
    assert mi(x, y) > 0.5
    assert abs(conditional_mi(x, y, z)) < 0.06  # X ⊥ Y | Z
    w = torch.randn(800, generator=g, dtype=F64)  # independent of everything: I(X;Y|W) ≈ I(X;Y)
    assert conditional_mi(x, y, w) == pytest.approx(mi(x, y), abs=0.1)


def test_entropy_known_answers() -> None:
    g = torch.Generator().manual_seed(10)
    assert entropy(2 * torch.rand(1000, generator=g, dtype=F64)) == pytest.approx(1.0, abs=0.1)  # log2(2)
    gauss = 0.5 * math.log2(2 * math.pi * math.e)
    assert entropy(torch.randn(1000, generator=g, dtype=F64)) == pytest.approx(gauss, abs=0.1)


def test_batch_ksg_stack_equals_one_batch_at_a_time() -> None:
    from reciperl.analysis.ksg import BatchKSG

    g = torch.Generator().manual_seed(4)
    batches = [{"x": torch.randn(32, 3, generator=g, dtype=F64), "y": torch.randn(32, generator=g, dtype=F64)}
               for _ in range(3)]
    for zscore in (False, True):
        engine = BatchKSG(["x", "y"], [("x", "y"), ("y", "x")], zscore=zscore)
        dist, constant = engine.prepare_stack(batches, torch.Generator().manual_seed(1))
        gen = torch.Generator().manual_seed(1)  # the same noise stream, batch by batch
        for i, b in enumerate(batches):
            d1, c1 = engine.prepare(b, gen)
            assert np.array_equal(dist[i], d1) and np.array_equal(constant[i], c1)
            assert np.array_equal(engine.estimate(dist, constant)[i], engine.estimate(d1, c1))
        # the first batch's noise is what mi draws first from a generator in the same state
        first = mi(batches[0]["x"], batches[0]["y"], zscore=zscore, generator=torch.Generator().manual_seed(1))
        assert engine.estimate(dist, constant)[0, 0] == pytest.approx(first, abs=1e-12)
    with pytest.raises(ValueError, match="equal shapes"):
        engine.prepare_stack([batches[0], {"x": torch.randn(16, 3), "y": torch.randn(16)}])
