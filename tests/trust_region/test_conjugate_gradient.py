import torch

from reciperl.trust_region import conjugate_gradient


def _spd(n, seed):
    g = torch.Generator().manual_seed(seed)
    m = torch.randn(n, n, generator=g, dtype=torch.float64)
    return m @ m.T + n * torch.eye(n, dtype=torch.float64), torch.randn(n, generator=g, dtype=torch.float64)


def test_matches_linalg_solve():
    A, b = _spd(10, 0)
    x, res = conjugate_gradient(lambda v: A @ v, b, iters=10, tol=1e-20)
    torch.testing.assert_close(x, torch.linalg.solve(A, b), rtol=1e-8, atol=1e-8)
    assert res < 1e-12
    # The reported residual is rᵀr at the returned x.
    r = b - A @ x
    assert abs(torch.dot(r, r).item() - res) < 1e-12


def test_early_exit_on_tolerance_and_truncation():
    A, b = _spd(10, 1)
    calls = []

    def avp(v):
        calls.append(1)
        return A @ v

    x, res = conjugate_gradient(avp, b, iters=50, tol=1e-10)
    assert res < 1e-10
    assert len(calls) <= 11  # exact in n steps in exact arithmetic; tolerance stops it early
    # A truncated run is not converged but reports a residual smaller than ‖b‖².
    _, res2 = conjugate_gradient(lambda v: A @ v, b, iters=2)
    assert 1e-10 < res2 < torch.dot(b, b).item()


def test_zero_rhs_and_non_positive_curvature():
    A, _ = _spd(4, 2)
    x, res = conjugate_gradient(lambda v: A @ v, torch.zeros(4, dtype=torch.float64))
    assert torch.equal(x, torch.zeros(4, dtype=torch.float64)) and res == 0.0
    # Negative-definite "A": stop without producing a step.
    x, res = conjugate_gradient(lambda v: -v, torch.ones(3, dtype=torch.float64))
    assert torch.equal(x, torch.zeros(3, dtype=torch.float64)) and res == 3.0
