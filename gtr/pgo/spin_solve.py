"""Spin graph, the solve: pair measurements δ_j − δ_i → one correction δ per keyframe about the axis.

Degrees; keyframes indexed 0..n − 1 in order, δ_0 = 0 (keyframe 0 defines the object frame). A pair
is ``(i, j, δ_j − δ_i, weight)`` with i < j, measured by circular correlation of the two keyframes'
unwrapped print strips (``gtr.pgo.spin``). Pairs a few keyframes apart are reliable (their true shift is
small); far pairs alias on repeated marks and camera-fixed appearance. The near chain sets the
corrections; a far pair is kept only where it agrees with them within a gate that grows with the
distance and with the turning intervals between the two that no near pair measures (there the near
solution is the constant-rate prior's guess and a far pair the only measurement), and then refines them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from gtr.lm import robust_weights
from gtr.pgo.spin_axis import wrap_deg

Pair = tuple[int, int, float, float]   # (i, j, δ_j − δ_i in degrees, weight)


class SolveSettings(Protocol):
    """What the solve reads of ``gtr.pgo.spin.SpinGraphConfig`` (its docs hold the meanings)."""

    near_keyframes: int
    far_gate_deg: float
    far_gate_per_keyframe: float
    far_gate_per_gap_deg: float
    rate_weight: float
    hold_weight: float
    kernel_deg: tuple[float, ...]


@dataclass
class SpinSolution:
    delta: np.ndarray       # [n] corrections (degrees about the axis, object frame), delta[0] = 0
    near: list[Pair]        # pairs up to ``near_keyframes`` apart
    far: list[Pair]         # farther pairs kept by the gate
    agreement: float        # share of all measured pairs within 3° of the solution
    coverage: float         # share of the pure-spin keyframe intervals inside a kept pair
    near_agreement: float   # share of the near pairs within 3° of the solution


def solve_corrections(pairs: list[Pair], pure: list[bool], frames: list[int], turned: np.ndarray | None,
                      config: SolveSettings) -> SpinSolution | None:
    """The corrections δ of ``len(pure)`` keyframes from the pair measurements (module docstring).
    ``pure[k]``: keyframe k differs from k − 1 by a spin about the axis (the constant-rate prior holds
    there); ``frames``: their frame indices (the prior's time spacing); ``turned``: the tracker's
    cumulative turn about the axis per keyframe (degrees; the prior then holds the corrected turn's rate),
    or None (it holds the correction's). None when no near pair was measured."""
    n = len(pure)
    near = [p for p in pairs if p[1] - p[0] <= config.near_keyframes]
    if not near:
        return None
    delta = _solve(n, near, pure, frames, config, turned=turned)
    turning = np.array(pure[1:], bool)
    # Turning intervals no near pair spans, counted up to each keyframe: the far gate widens per one crossed.
    unmeasured = np.concatenate([[0], np.cumsum(turning & ~_spanned(near, n))])
    far = [p for p in pairs if p[1] - p[0] > config.near_keyframes and
           abs(wrap_deg(delta[p[1]] - delta[p[0]] - p[2])) <= max(config.far_gate_deg,
                                                               config.far_gate_per_keyframe * (p[1] - p[0]))
           + config.far_gate_per_gap_deg * (unmeasured[p[1]] - unmeasured[p[0]])]
    if far:
        delta = _solve(n, near + far, pure, frames, config, start=delta, turned=turned)
    spanned = _spanned(near + far, n)
    coverage = float(spanned[turning].mean()) if turning.any() else 0.0
    return SpinSolution(delta, near, far, _share_explained(delta, pairs), coverage, _share_explained(delta, near))


def _spanned(pairs: list[Pair], n: int) -> np.ndarray:
    """[n − 1] bool: keyframe intervals (k − 1, k) that lie inside some pair (i, j, ·, ·), i < k ≤ j."""
    spanned = np.zeros(n - 1, bool)
    for i, j, _, _ in pairs:
        spanned[i:j] = True
    return spanned


def _share_explained(delta: np.ndarray, pairs: list[Pair], tol_deg: float = 3.0) -> float:
    """Share of the pair measurements (i, j, δ_j − δ_i, weight) within ``tol_deg`` of the corrections ``delta``."""
    return float(np.mean([abs(wrap_deg(delta[j] - delta[i] - d)) <= tol_deg for i, j, d, _ in pairs]))


def _solve(n: int, pairs: list[Pair], pure: list[bool], frames: list[int],
           config: SolveSettings, start: np.ndarray | None = None, turned: np.ndarray | None = None
           ) -> np.ndarray:
    """Robust 1-D least squares for δ [n] (degrees): pair terms δ_j − δ_i = d_ij (graduated Cauchy),
    the constant-rate prior across pure-spin keyframes, the constant-correction prior elsewhere, δ_0 = 0;
    from ``start`` (with the narrowest two kernel scales only) when given."""
    i_idx = np.array([p[0] for p in pairs])
    j_idx = np.array([p[1] for p in pairs])
    measured = np.array([p[2] for p in pairs])
    base_weight = np.array([p[3] for p in pairs])
    t = np.asarray(frames, dtype=np.float64)
    rows_prior, rhs_prior = [], []
    for k in range(1, n):
        if pure[k] and k + 1 < n and pure[k + 1]:  # constant rate over k-1, k, k+1 (frame-time spacing)
            a, b = t[k] - t[k - 1], t[k + 1] - t[k]
            row = np.zeros(n)
            row[k - 1], row[k], row[k + 1] = 1.0 / a, -(1.0 / a + 1.0 / b), 1.0 / b
            row = row * config.rate_weight * np.sqrt(a * b)
            rows_prior.append(row)
            # The turn, not the correction, keeps its rate: row · (ψ + δ) = 0 with ψ the estimated spin.
            rhs_prior.append(-float(row @ turned) if turned is not None else 0.0)
        elif not pure[k] or not pure[k - 1]:
            # Not a pure spin (the tilt), or a lone one no constant-rate row reaches (a spin-like step inside
            # the tilt): no turn about the axis, as the tracker's coasting stop assumes.
            row = np.zeros(n)
            row[k - 1], row[k] = -1.0, 1.0
            rows_prior.append(row * config.hold_weight)
            rhs_prior.append(-float(row @ turned) * config.hold_weight if turned is not None else 0.0)
    anchor = np.zeros(n)
    anchor[0] = 100.0
    prior = np.array(rows_prior + [anchor]) if rows_prior else anchor[None]
    prior_target = np.array(rhs_prior + [0.0])
    delta = np.zeros(n) if start is None else start.copy()
    for scale in config.kernel_deg if start is None else config.kernel_deg[-2:]:
        for _ in range(5):
            residual = wrap_deg(delta[j_idx] - delta[i_idx] - measured)
            weight = base_weight * robust_weights(np.abs(residual), "cauchy", scale)
            rows = np.zeros((len(pairs), n))
            rows[np.arange(len(pairs)), j_idx] = 1.0
            rows[np.arange(len(pairs)), i_idx] = -1.0
            sqrt_w = np.sqrt(weight)
            # Linearised about delta: (δ_j − δ_i) − d wrapped = residual → solve for the step.
            A = np.vstack([rows * sqrt_w[:, None], prior])
            b = np.concatenate([-residual * sqrt_w, prior_target - prior @ delta])
            step = np.linalg.lstsq(A, b, rcond=None)[0]
            delta = delta + step
            if np.abs(step).max() < 1e-3:
                break
    return delta - delta[0]
