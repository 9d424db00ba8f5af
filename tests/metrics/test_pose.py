"""Pose metrics: zero for GT input, known values for known perturbations, AUC definition."""

from __future__ import annotations

import numpy as np
import pytest

from gtr.geometry import make_pose, rotation_about
from gtr.metrics.pose import add_errors, adds_errors, align_first_frame, auc_percent, evaluate_poses
from gtr.synth.trajectory import TurntableTrajectory

GT = TurntableTrajectory().poses(40)
POINTS = np.random.default_rng(0).uniform(-0.05, 0.05, (500, 3))


def in_own_frame(gt: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """GT expressed in another object frame (as a tracker reports it): P_t = G_t · X."""
    return gt @ offset


def test_gt_input_scores_zero():
    pred = in_own_frame(GT, make_pose(rotation_about([1, 2, 3], 0.7), np.array([0.01, -0.02, 0.03])))
    metrics = evaluate_poses(pred, GT, POINTS)
    assert metrics.R_err_deg < 1e-4 and metrics.T_err_mm < 1e-6
    assert metrics.ADD_auc == pytest.approx(100.0, abs=0.06) and metrics.ADDS_auc == pytest.approx(100.0, abs=0.06)
    assert metrics.missing == 0


def test_known_rotation_and_translation_perturbation():
    """Frames t>0 rotated by 5° about the object's z axis and shifted 3 mm along camera x."""
    perturbed = GT.copy()
    shift = make_pose(np.eye(3), np.array([0.003, 0.0, 0.0]))
    spin = make_pose(rotation_about([0, 0, 1], np.radians(5.0)), np.zeros(3))
    perturbed[1:] = shift @ GT[1:] @ spin
    metrics = evaluate_poses(perturbed, GT, POINTS)
    n = len(GT)
    assert metrics.R_err_deg == pytest.approx(5.0 * (n - 1) / n, abs=1e-4)
    assert metrics.T_err_mm == pytest.approx(3.0 * (n - 1) / n, abs=1e-6)
    assert metrics.per_frame["R_err_deg"][0] == pytest.approx(0.0, abs=1e-4)


def test_add_of_a_pure_translation_is_its_length():
    shifted = GT.copy()
    shifted[:, :3, 3] += [0.0, 0.004, 0.003]
    np.testing.assert_allclose(add_errors(shifted, GT, POINTS), 0.005, atol=1e-12)
    assert (adds_errors(shifted, GT, POINTS) <= 0.005 + 1e-12).all()


def test_adds_ignores_a_symmetry_rotation():
    ring = np.stack([np.cos(a := np.linspace(0, 2 * np.pi, 3600, endpoint=False)), np.sin(a), 0 * a], 1) * 0.03
    turned = GT @ make_pose(rotation_about([0, 0, 1], np.radians(40)), np.zeros(3))
    assert adds_errors(turned, GT, ring).max() < 1e-4
    assert add_errors(turned, GT, ring).min() > 0.02


def test_first_frame_alignment_formula():
    pred = in_own_frame(GT, make_pose(np.eye(3), np.array([0.0, 0.0, 0.1])))
    np.testing.assert_allclose(align_first_frame(pred, GT), GT, atol=1e-12)


def test_auc_definition():
    assert auc_percent(np.zeros(10)) == pytest.approx(100.0, abs=0.06)
    assert auc_percent(np.full(10, 0.05)) == pytest.approx(50.0, abs=0.1)
    assert auc_percent(np.full(10, 0.2)) == 0.0
    assert auc_percent(np.array([0.0, np.inf])) == pytest.approx(50.0, abs=0.06)


def test_missing_frames_count_as_failures():
    pred = GT.copy()
    pred[5] = np.nan
    metrics = evaluate_poses(pred, GT, POINTS)
    assert metrics.missing == 1 and metrics.R_err_deg < 1e-4
    assert metrics.ADD_auc == pytest.approx(100.0 * (len(GT) - 1) / len(GT), abs=0.1)
    assert metrics.per_frame["ADD_m"][5] is None


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="Got|got"):
        evaluate_poses(GT[:3], GT, POINTS)
