"""The shared Levenberg–Marquardt loop and robust kernels (gtr/lm.py)."""

import numpy as np
import pytest
import torch

from gtr.lm import KERNELS, Linearisation, levenberg_marquardt, robust_cost, robust_weights


@pytest.mark.parametrize("kernel", KERNELS)
def test_weights_are_the_cost_derivative_in_numpy_and_torch(kernel):
    norms = np.array([0.01, 0.3, 0.99, 1.5, 4.0, 30.0])
    delta, h = 1.0, 1e-6
    weights = robust_weights(norms, kernel, delta)
    np.testing.assert_allclose(robust_weights(torch.tensor(norms), kernel, delta).numpy(), weights, rtol=1e-12)
    # IRLS: d/dr Σ ρ(r²) = 2 r w(r), per residual.
    numeric = np.array([(robust_cost(np.array([r + h]), kernel, delta) - robust_cost(np.array([r - h]), kernel, delta))
                        / (2 * h) for r in norms])
    np.testing.assert_allclose(numeric, 2 * norms * weights, rtol=1e-5)
    assert robust_cost(torch.tensor(norms), kernel, delta) == pytest.approx(robust_cost(norms, kernel, delta))


def test_unknown_kernel_is_refused():
    with pytest.raises(ValueError, match="kernel must be one of"):
        robust_weights(np.ones(3), "tukey", 1.0)


def _exponential_fit():
    """y = a · exp(b x) with a = 2, b = −1.5, from a start far enough that early steps overshoot."""
    x = np.linspace(0.0, 3.0, 40)
    y = 2.0 * np.exp(-1.5 * x)

    def residual(p):
        return p[0] * np.exp(p[1] * x) - y

    def linearise(p):
        r = residual(p)
        J = np.stack([np.exp(p[1] * x), p[0] * x * np.exp(p[1] * x)], 1)
        return Linearisation(J.T @ J, J.T @ r, float(r @ r))

    return residual, linearise


def test_levenberg_marquardt_reaches_the_minimum_and_never_raises_the_cost():
    residual, linearise = _exponential_fit()
    costs = []

    def recording(p):
        lin = linearise(p)
        costs.append(lin.cost)
        return lin

    result = levenberg_marquardt(np.array([5.0, 2.0]), recording, lambda p, d: p + d, damping=1e-2,
                                 max_trials=200, converged=lambda d, before, after: np.abs(d).max() < 1e-12)
    np.testing.assert_allclose(result.state, [2.0, -1.5], atol=1e-8)
    assert result.converged and result.trials > result.steps  # some trials were undone
    accepted = [costs[0]]
    for c in costs[1:]:
        if c <= accepted[-1]:
            accepted.append(c)
    assert result.linearisation.cost == pytest.approx(accepted[-1])
    assert result.linearisation.cost < 1e-16


def test_cost_only_trials_give_the_same_path_and_budgets_hold():
    residual, linearise = _exponential_fit()
    start = np.array([5.0, 2.0])
    full = levenberg_marquardt(start, linearise, lambda p, d: p + d, damping=1e-2, max_steps=6)
    cheap = levenberg_marquardt(start, linearise, lambda p, d: p + d, damping=1e-2, max_steps=6,
                                cost=lambda p: float(residual(p) @ residual(p)))
    np.testing.assert_allclose(cheap.state, full.state, rtol=1e-14)
    assert (cheap.steps, cheap.trials, cheap.damping) == (full.steps, full.trials, full.damping)
    assert full.steps == 6 and not full.converged
    assert levenberg_marquardt(start, linearise, lambda p, d: p + d, max_trials=3).trials == 3
    # A step that can only make things worse: every trial undone, the state kept.
    stuck = levenberg_marquardt(start, linearise, lambda p, d: p + 10.0, max_rejections=4)
    assert (stuck.steps, stuck.trials) == (0, 4)
    np.testing.assert_array_equal(stuck.state, start)
    capped = levenberg_marquardt(start, linearise, lambda p, d: p + 10.0, damping=1.0, max_damping=1e2)
    assert capped.trials == 3 and capped.damping == pytest.approx(1e3)
