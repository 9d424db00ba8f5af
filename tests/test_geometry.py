"""gtr.geometry's plane fit against a known plane, and its seeded point subsample."""

from __future__ import annotations

import numpy as np

from gtr.geometry import ransac_plane, subsample


def _table(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """Points of the plane n·x + d = 0 (1 mm noise) with 3 % of them 3–5 mm off it on one side and 30 %
    on another plane (a wall), and the plane."""
    normal = np.array([0.0, -0.93969262, -0.34202014])
    offset = -0.2933
    e1 = np.array([1.0, 0.0, 0.0])
    e2 = np.cross(normal, e1)
    uv = rng.uniform(-0.15, 0.15, (3000, 2))
    on = -offset * normal + uv[:, :1] * e1 + uv[:, 1:] * e2 + rng.normal(0, 0.001, (3000, 1)) * normal
    off = on[:90] + rng.uniform(0.003, 0.005, (90, 1)) * normal
    wall = np.column_stack([rng.uniform(-0.2, 0.2, 1300), rng.uniform(-0.3, 0.0, 1300), np.full(1300, 1.1)])
    return np.concatenate([on, off, wall]), normal, offset


def test_ransac_plane_finds_the_table_and_is_deterministic():
    points, normal, offset = _table(np.random.default_rng(3))
    plane, inliers = ransac_plane(points, 0.005, np.random.default_rng(0))
    sign = np.sign(plane[:3] @ normal)
    angle = np.degrees(np.arccos(min(1.0, abs(plane[:3] @ normal))))
    # a plain fit to the points within 5 mm is 0.077 mm off (pulled by the 3 % at 3–5 mm): this 0.014 mm
    assert angle < 0.1 and abs(sign * plane[3] - offset) < 4e-5, (angle, plane, offset)
    assert inliers[:3000].mean() > 0.99 and not inliers[3090:].any()
    again, _ = ransac_plane(points, 0.005, np.random.default_rng(0))
    assert np.array_equal(plane, again)


def test_subsample_draws_distinct_rows_the_same_way_each_time_and_keeps_small_sets_whole():
    points = np.arange(3000, dtype=float).reshape(1000, 3)
    drawn = subsample(points, 100)
    assert drawn.shape == (100, 3)
    assert len(np.unique(drawn[:, 0])) == 100 and np.isin(drawn[:, 0], points[:, 0]).all()
    np.random.seed(5)  # the global state does not matter
    assert np.array_equal(drawn, subsample(points, 100))
    assert not np.array_equal(drawn, subsample(points, 100, seed=1))
    assert np.array_equal(subsample(points[:50], 100), points[:50])
