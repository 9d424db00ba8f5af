"""The symmetry axis's surface-of-revolution test under depth noise (metres)."""

from __future__ import annotations

import numpy as np
import pytest

from gtr.pgo.spin_axis import axis_fit

AXIS = (np.array([0.0, 0.0, 1.0]), np.zeros(3))


def _cylinder(rng: np.random.Generator, n: int, radius_m: float, noise_m: float) -> np.ndarray:
    theta = rng.uniform(0, 2 * np.pi, n)
    height = rng.uniform(0.0, 0.12, n)
    r = radius_m + rng.normal(0.0, noise_m, n)
    return np.stack([r * np.cos(theta), r * np.sin(theta), height], axis=1)


def test_depth_noise_does_not_make_a_can_look_like_a_spray_but_a_nozzle_still_does():
    rng = np.random.default_rng(0)
    # A view's 2 mm mantle cloud with 2 mm radial noise: most single points lie over 1.5 mm off the profile.
    noisy_can = _cylinder(rng, 8000, 0.033, 0.002)
    assert axis_fit(noisy_can, AXIS, 0.002) > 0.98
    assert axis_fit(_cylinder(rng, 8000, 0.033, 0.0001), AXIS, 0.002) > 0.99
    # A nozzle: the mantle 5 mm out over a 40° sector of the top 3 cm, on top of the noise (~3 % of it).
    nozzle = noisy_can.copy()
    angle = np.degrees(np.arctan2(nozzle[:, 1], nozzle[:, 0]))
    out = (np.abs(angle) < 20.0) & (nozzle[:, 2] > 0.09)
    nozzle[out, :2] *= (1.0 + 0.005 / 0.033)
    assert 0.9 < axis_fit(nozzle, AXIS, 0.002) < 0.98
    # The same share of points thrown off at random (flying pixels) is not a shape: cells' medians hold.
    scattered = noisy_can.copy()
    pick = rng.choice(len(scattered), int(out.sum()), replace=False)
    scattered[pick, :2] *= (1.0 + 0.005 / 0.033)
    assert axis_fit(scattered, AXIS, 0.002) > 0.98


def test_radius_residual_is_the_lexsort_median_bit_for_bit():
    """The faster per-bin ordering gives the same residuals as the plain two-key lexsort, ties included."""
    from gtr.pgo.spin_axis import perpendicular_basis, radius_residual

    rng = np.random.default_rng(11)
    for trial in range(20):
        n = int(rng.integers(5, 3000))
        points = rng.normal(size=(n, 3)) * [0.03, 0.03, 0.06]
        if trial % 2:  # repeated radii: ties inside a bin
            points[: n // 3] = points[n // 3: 2 * (n // 3)]
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        axis = (direction, rng.normal(size=3) * 0.01)
        bin_m = float(rng.uniform(0.001, 0.01))
        rel = points - axis[1]
        h = rel @ direction
        r = np.linalg.norm(rel - h[:, None] * direction, axis=1)
        bins = np.floor((h - h.min()) / bin_m).astype(int)
        order = np.lexsort((r, bins))
        starts = np.searchsorted(bins[order], np.arange(bins.max() + 1))
        ends = np.searchsorted(bins[order], np.arange(bins.max() + 1), side="right")
        expected = r - r[order][np.clip((starts + ends - 1) // 2, 0, n - 1)][bins]
        np.testing.assert_array_equal(radius_residual(points, axis, bin_m), expected)
    assert perpendicular_basis(direction)[0] @ direction == pytest.approx(0.0, abs=1e-12)
