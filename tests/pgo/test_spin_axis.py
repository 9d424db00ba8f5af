"""The symmetry axis's surface-of-revolution test under depth noise (metres)."""

from __future__ import annotations

import numpy as np

from gtr.pgo.spin_axis import axis_fit

AXIS = (np.array([0.0, 0.0, 1.0]), np.zeros(3))


def _cylinder(rng: np.random.Generator, n: int, radius_m: float, noise_m: float) -> np.ndarray:
    theta = rng.uniform(0, 2 * np.pi, n)
    height = rng.uniform(0.0, 0.12, n)
    r = radius_m + rng.normal(0.0, noise_m, n)
    return np.stack([r * np.cos(theta), r * np.sin(theta), height], axis=1)


def test_depth_noise_does_not_make_a_can_look_like_a_spray_but_a_nozzle_still_does():
    rng = np.random.default_rng(0)
    noisy_can = _cylinder(rng, 4000, 0.033, 0.0015)          # 1.5 mm radial noise (a fused noisy model)
    assert axis_fit(noisy_can, AXIS, 0.002) < 0.8             # the fixed 1.5 mm tolerance calls it "not round"
    assert axis_fit(noisy_can, AXIS, 0.002, noise_sigmas=3.0) > 0.98
    clean = _cylinder(rng, 4000, 0.033, 0.0001)
    assert axis_fit(clean, AXIS, 0.002, noise_sigmas=3.0) == axis_fit(clean, AXIS, 0.002)  # noise-free: 1.5 mm
    # A nozzle: 10 % of the mantle's points 8 mm outside the radius on one side, on top of the noise.
    nozzle = noisy_can.copy()
    side = rng.choice(len(nozzle), 400, replace=False)
    nozzle[side, 0] += 0.008 * np.sign(nozzle[side, 0])
    assert axis_fit(nozzle, AXIS, 0.002, noise_sigmas=3.0) < 0.95
