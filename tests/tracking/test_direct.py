"""Joint photometric + geometric refinement: Jacobians (float64 finite differences) and accuracy."""

from __future__ import annotations

import numpy as np

from gtr.geometry import geodesic_deg, make_pose, rotation_about, transform_points, invert_pose
from gtr.tracking.direct import (GeometricTarget, _exp, align, anchor_terms, geometric_terms, photometric_image,
                                 sample_target)
from gtr.tracking.features import to_gray
from gtr.tracking.geometry3d import frame_cloud

POSE = make_pose(rotation_about([1, 2, 3], 0.5), np.array([0.1, 0.0, 0.5]))


def numeric_jacobian(f, pose, *args):
    return np.stack([(f(_exp(e) @ pose, *args)[0] - f(_exp(-e) @ pose, *args)[0]) / 2e-6
                     for e in np.eye(6) * 1e-6], axis=1)


def test_geometric_and_anchor_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(30, 3))
    target = GeometricTarget(rng.normal(size=(30, 3)) * 0.05 + [0, 0, 0.5], rng.normal(size=(30, 3)) * 0.05,
                             normals / np.linalg.norm(normals, axis=1, keepdims=True))
    np.testing.assert_allclose(geometric_terms(POSE, target)[1], numeric_jacobian(geometric_terms, POSE, target),
                               atol=1e-7)
    start = POSE @ _exp(np.array([0.01, 0, 0, 0, 0.01, 0]))
    anchors = rng.normal(size=(8, 3)) * 0.05
    np.testing.assert_allclose(anchor_terms(POSE, start, anchors)[1],
                               numeric_jacobian(anchor_terms, POSE, start, anchors), atol=1e-7)


def test_refinement_recovers_a_perturbation_on_a_bottle(bottle_sequence):
    """The texture fixes the spin that the bottle's shape cannot see; the shape fixes the rest."""
    seq = bottle_sequence
    kf, cur = 2, 5
    target = sample_target(photometric_image(to_gray(seq.rgb(kf))), seq.depth_m(kf), seq.mask(kf), seq.K,
                           seq.gt_pose(kf))
    cloud = frame_cloud(seq.depth_m(cur), seq.K, seq.mask(cur), 0.003)
    points = np.asarray(cloud.points)
    geometric = GeometricTarget(points, transform_points(invert_pose(seq.gt_pose(cur)), points),
                                np.asarray(cloud.normals) @ seq.gt_pose(cur)[:3, :3])
    truth = seq.gt_pose(cur)
    start = make_pose(rotation_about([0.2, 0.3, 1.0], np.radians(2.0)), np.array([0.002, -0.001, 0.0])) @ truth
    result = align(start, seq.K, target, photometric_image(to_gray(seq.rgb(cur))), geometric, 0.001)
    assert geodesic_deg(result.ob_in_cam[:3, :3], truth[:3, :3]) < 0.3
    assert np.linalg.norm(result.ob_in_cam[:3, 3] - truth[:3, 3]) < 0.001
    # Without the image term nothing moves the spin back (only the anchor-free geometry).
    alone = align(start, seq.K, None, None, geometric, 0.001)
    assert np.linalg.norm(alone.ob_in_cam[:3, 3] - truth[:3, 3]) < 0.001
