"""Levenberg–Marquardt with multiplicative damping, and the robust (IRLS) kernels: the loop and the weights
that the tracker's direct alignment (numpy, 6 unknowns), the reprojection pose graph (torch, 6N unknowns)
and the spin graph's 1-D solve share.

The loop minimises a cost over a state that only the caller knows how to move: ``linearise(state)`` gives
the Gauss–Newton system (H, g) and the cost at ``state``; ``retract(state, delta)`` applies the step
δ = −(H + λ (diag(H) + 1e-9 I))⁻¹ g. A step that raises the cost is undone and λ raised tenfold; an
accepted one lowers λ tenfold. So the estimate never ends worse than it started.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Generic, TypeVar

import numpy as np
import torch

KERNELS = ("huber", "cauchy", "none")

State = TypeVar("State")
Array = TypeVar("Array", np.ndarray, torch.Tensor)


def robust_weights(norms: Array, kernel: str, delta: float) -> Array:
    """IRLS weights ρ'(r²) of residual norms ``norms`` (≥ 0, any unit; ``delta`` in the same unit).

    huber: 1 within ``delta``, delta / r beyond; cauchy: 1 / (1 + (r / delta)²); none: 1. numpy or torch in,
    the same out."""
    xp = torch if isinstance(norms, torch.Tensor) else np
    if kernel == "huber":
        return xp.where(norms <= delta, xp.ones_like(norms), delta / xp.clip(norms, 1e-12, None))
    if kernel == "cauchy":
        return 1.0 / (1.0 + (norms / delta) ** 2)
    if kernel == "none":
        return xp.ones_like(norms)
    raise ValueError(f"kernel must be one of {KERNELS}. Got {kernel!r}")


def robust_cost(norms: Array, kernel: str, delta: float) -> float:
    """Σ ρ(r²) with ρ the kernel (Huber, Cauchy or plain squares) over residual norms ``norms``: unit²."""
    xp = torch if isinstance(norms, torch.Tensor) else np
    r2 = norms ** 2
    if kernel == "huber":
        cost = xp.where(norms <= delta, r2, 2 * delta * norms - delta ** 2)
    elif kernel == "cauchy":
        cost = delta ** 2 * xp.log1p(r2 / delta ** 2)
    elif kernel == "none":
        cost = r2
    else:
        raise ValueError(f"kernel must be one of {KERNELS}. Got {kernel!r}")
    return float(cost.sum())


@dataclass
class Linearisation:
    """The Gauss–Newton system at one state: ``hessian`` [n, n], ``gradient`` [n] (numpy or torch), the cost
    there, and whatever else the caller wants back with it (``extra``)."""

    hessian: Any
    gradient: Any
    cost: float
    extra: Any = None


@dataclass
class LMResult(Generic[State]):
    state: State
    linearisation: Linearisation | None  # at ``state``; None when a cost-only trial ended the loop there
    steps: int                           # accepted steps
    trials: int                          # linear solves (accepted and undone)
    damping: float                       # λ at the end (to carry on from)
    converged: bool                      # stopped by ``converged``, not by a budget or the damping


def damped_step(hessian: Array, gradient: Array, damping: float) -> Array:
    """δ = −(H + λ (diag(H) + 1e-9 I))⁻¹ g (numpy or torch)."""
    if isinstance(hessian, torch.Tensor):
        eye = torch.eye(len(hessian), dtype=hessian.dtype)
        return -torch.linalg.solve(hessian + damping * (torch.diag(torch.diagonal(hessian)) + eye * 1e-9), gradient)
    return -np.linalg.solve(hessian + damping * (np.diag(np.diag(hessian)) + np.eye(len(hessian)) * 1e-9), gradient)


def levenberg_marquardt(state: State, linearise: Callable[[State], Linearisation],
                        retract: Callable[[State, Any], State], *,
                        cost: Callable[[State], float] | None = None,
                        converged: Callable[[Any, float, float], bool] | None = None,
                        damping: float = 1e-4, min_damping: float = 1e-9,
                        max_damping: float = math.inf, max_steps: int | None = None, max_trials: int | None = None,
                        max_rejections: int | None = None) -> LMResult[State]:
    """Minimise from ``state`` (see the module docstring).

    ``cost``: the cost alone, cheaper than ``linearise``, to judge a trial (the system is then built only
    at accepted states); without it every trial is linearised and an accepted one's system reused.
    ``converged(delta, cost_before, cost_after)`` ends the loop after an accepted step. Budgets:
    ``max_steps`` accepted steps, ``max_trials`` solves in all, ``max_rejections`` in a row, or λ above
    ``max_damping`` after a rejection.
    """
    current = linearise(state)
    steps = trials = rejections = 0
    while max_steps is None or steps < max_steps:
        if max_trials is not None and trials >= max_trials:
            break
        trials += 1
        delta = damped_step(current.hessian, current.gradient, damping)
        trial = retract(state, delta)
        trial_lin = linearise(trial) if cost is None else None
        trial_cost = trial_lin.cost if trial_lin is not None else cost(trial)
        if not trial_cost <= current.cost:
            damping *= 10.0
            rejections += 1
            if damping > max_damping or (max_rejections is not None and rejections >= max_rejections):
                break
            continue
        steps += 1
        rejections = 0
        damping = max(damping / 10.0, min_damping)
        before, state = current.cost, trial
        if converged is not None and converged(delta, before, trial_cost):
            return LMResult(state, trial_lin, steps, trials, damping, True)
        current = trial_lin if trial_lin is not None else linearise(state)
    return LMResult(state, current, steps, trials, damping, False)
