"""The CartPole LQR expert: gain against a hand-derived linearisation and scipy, and 500 on 100 of 100 seeds."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from reciperl.experts.lqr import CartPoleLQR, cartpole_linearisation, cartpole_lqr_gain, solve_continuous_are


def _gym_step_derivative(x, force, g=9.8):
    """Gymnasium's CartPole accelerations (its step before the Euler update), at state x."""
    mc, mp, l = 1.0, 0.1, 0.5
    mt, pml = mc + mp, mp * l
    _, _, th, thd = x
    temp = (force + pml * thd**2 * np.sin(th)) / mt
    thacc = (g * np.sin(th) - np.cos(th) * temp) / (l * (4.0 / 3.0 - mp * np.cos(th) ** 2 / mt))
    xacc = temp - pml * thacc * np.cos(th) / mt
    return np.array([x[1], xacc, thd, thacc])


def test_exact_linearisation_is_the_jacobian_of_gymnasiums_equations():
    A, B = cartpole_linearisation("exact")
    h = 1e-6
    J = np.zeros((4, 4))
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        J[:, j] = (_gym_step_derivative(e, 0.0) - _gym_step_derivative(-e, 0.0)) / (2 * h)
    Bn = (_gym_step_derivative(np.zeros(4), h) - _gym_step_derivative(np.zeros(4), -h)) / (2 * h)
    np.testing.assert_allclose(A, J, atol=1e-6)
    np.testing.assert_allclose(B[:, 0], Bn, atol=1e-6)
    # the spec's hand values: den = l (4/3 − mp/mt) = 0.62121
    assert A[1, 2] == pytest.approx(-0.71707, abs=1e-5) and A[3, 2] == pytest.approx(15.7756, abs=1e-4)
    assert B[1, 0] == pytest.approx(0.97561, abs=1e-5) and B[3, 0] == pytest.approx(-1.46341, abs=1e-5)


@pytest.mark.parametrize("variant,expected", [("exact", [-2.236, -4.333, -40.96, -10.71]),
                                              ("paper", [-2.236, -3.531, -52.05, -10.34])])
def test_gain_values(variant, expected):
    np.testing.assert_allclose(cartpole_lqr_gain(variant), expected, atol=6e-3)
    assert cartpole_lqr_gain(variant)[0] == pytest.approx(-np.sqrt(5.0), abs=1e-9)  # K_x = −sqrt(q/r) for this A, B


def test_riccati_solution_satisfies_the_equation_and_matches_scipy():
    A, B = cartpole_linearisation("exact")
    Q, R = 5 * np.eye(4), np.eye(1)
    P = solve_continuous_are(A, B, Q, R)
    residual = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T) @ P + Q
    assert np.abs(residual).max() < 1e-8
    assert np.all(np.linalg.eigvals(A - B @ np.linalg.solve(R, B.T @ P)).real < 0)  # stabilising
    scipy = pytest.importorskip("scipy.linalg")
    np.testing.assert_allclose(P, scipy.solve_continuous_are(A, B, Q, R), rtol=1e-8)


def test_labels_a_whole_batch_in_one_call_and_refuses_unknown_variants():
    lqr = CartPoleLQR()
    x = torch.randn(1000, 4, generator=torch.Generator().manual_seed(0)) * 0.05
    a = lqr(x)
    assert a.shape == (1000,) and a.dtype == torch.int64
    expect = (-(x.double() @ torch.as_tensor(cartpole_lqr_gain()))) > 0
    assert torch.equal(a.bool(), expect)
    assert lqr.predict(x[0].numpy())[0] in (0, 1)
    with pytest.raises(ValueError, match="exact, paper"):
        cartpole_lqr_gain("nope")


@pytest.mark.parametrize("variant", ["exact", "paper"])
def test_balances_500_steps_on_100_of_100_gymnasium_seeds(variant):
    K = cartpole_lqr_gain(variant)
    env = gym.make("CartPole-v1")
    returns = []
    for seed in range(100):
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(int(-(K @ obs.astype(np.float64)) > 0))
            total += r
            done = term or trunc
        returns.append(total)
    assert returns == [500.0] * 100


def test_balances_500_steps_on_100_envs_of_the_batched_twin():
    from reciperl.envs.registry import make_vec_env
    from reciperl.evaluate.evaluation import evaluate_policy

    env = make_vec_env("reciperl/CartPole-v1", 100)
    ev = evaluate_policy(CartPoleLQR(), env, 100, seed=0)
    assert ev["returns"] == [500.0] * 100
