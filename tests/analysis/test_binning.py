"""Binning estimator (Shwartz-Ziv & Tishby): patterns, plug-in entropies, I(X;T) = H(T) − H(T|X)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from reciperl.analysis import BinnedEstimate, bin_layer, entropy_binned, mi_binned

F64 = torch.float64




def test_bin_layer_patterns() -> None:
    t = torch.tensor([[0.01, -0.5], [0.02, -0.49], [0.9, 0.9], [0.01, -0.5]])
    ids = bin_layer(t)  # 30 edges on [-1, 1]: width 2/29 ≈ 0.069, so rows 0, 1 and 3 share a pattern
    assert ids.tolist() == [0, 0, 1, 0]
    # np.digitize's convention with the paper's linspace(-1, 1, 30)
    edges = np.linspace(-1, 1, 30)
    x = np.random.default_rng(0).uniform(-1.2, 1.2, size=(200, 3))
    per_neuron = np.digitize(x, edges)
    expected = np.unique(per_neuron, axis=0, return_inverse=True)[1].reshape(-1)
    assert np.array_equal(bin_layer(x).numpy(), expected)
    assert np.array_equal(bin_layer(x, edges=edges).numpy(), expected)


def test_uniform_entropy_with_fixed_width() -> None:
    u = 2 * torch.rand(1000, generator=torch.Generator().manual_seed(0), dtype=F64)
    est = entropy_binned(u, width=0.5)  # 4 bins of width 0.5 on [0, 2]
    assert isinstance(est, BinnedEstimate)
    assert est.patterns == 4 and est.value == pytest.approx(2.0, abs=0.01)
    assert est.ceiling == pytest.approx(math.log2(1000)) and float(est) == est.value
    assert entropy_binned(u, width=0.25).value == pytest.approx(3.0, abs=0.02)


def test_deterministic_network_mi_equals_entropy() -> None:
    g = torch.Generator().manual_seed(1)
    x = torch.randn(256, 4, generator=g, dtype=F64)  # distinct inputs
    t = torch.tanh(x @ torch.randn(4, 8, generator=g, dtype=F64))
    h = entropy_binned(t)
    i = mi_binned(x, t)
    assert i.value == pytest.approx(h.value, abs=1e-12) and i.patterns == h.patterns
    # 8 neurons, 29 bins each: (almost) every sample has its own pattern: the estimate sits at log2 N
    assert h.patterns > 240 and h.value <= h.ceiling
    coarse = entropy_binned(t, bins=3)  # two interior bins: patterns merge, H drops
    assert coarse.patterns < h.patterns and coarse.value < h.value


def test_saturated_and_single_pattern_flags() -> None:
    x = torch.arange(16, dtype=F64)[:, None] / 8 - 1
    assert "saturated" in entropy_binned(x, bins=100).flags
    est = entropy_binned(torch.zeros(10, 3))
    assert est.value == 0.0 and est.patterns == 1 and "single_pattern" in est.flags
    assert "out_of_range" in entropy_binned(torch.tensor([0.0, 3.0])).flags


def test_mi_with_labels_and_noise() -> None:
    # T = (Y, noise bit): I(Y;T) = H(Y) = 1 bit, while H(T) = 2 bits
    y = torch.tensor([0, 1] * 50)
    noise_bit = torch.tensor(([0] * 2 + [1] * 2) * 25)
    t = torch.stack([y.to(F64) * 0.5, noise_bit.to(F64) * 0.5 - 0.5], dim=1)
    assert entropy_binned(t).value == pytest.approx(2.0)
    assert mi_binned(y, t).value == pytest.approx(1.0)
    assert mi_binned(torch.zeros(100, dtype=torch.long), t).value == pytest.approx(0.0)  # constant X
    with pytest.raises(ValueError, match="samples"):
        mi_binned(y[:-1], t)
    with pytest.raises(ValueError, match="increasing"):
        bin_layer(t, edges=[0.0, 0.0, 1.0])
