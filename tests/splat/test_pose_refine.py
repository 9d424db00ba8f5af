"""Render-and-compare recovers a perturbed pose on a textured synthetic object."""

from __future__ import annotations

import numpy as np
import pytest

from gtr.geometry import geodesic_deg, rotation_about
from gtr.splat.pose import PoseRefineConfig, pose_loss, refine_pose
from tests.splat.conftest import view_of


def _perturbed(pose: np.ndarray, seed: int, deg: float = 3.0, metres: float = 0.005) -> np.ndarray:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    shift = rng.normal(size=3)
    out = pose.copy()
    out[:3, :3] = rotation_about(axis / np.linalg.norm(axis), np.deg2rad(deg)) @ pose[:3, :3]
    out[:3, 3] += metres * shift / np.linalg.norm(shift)
    return out


@pytest.mark.parametrize("frame, seed", [(2, 0), (2, 1), (1, 2)])
def test_recovers_3deg_5mm_to_half_degree_and_1mm(splat_sequence, first_frame_fit, frame, seed):
    _, result, _ = first_frame_fit
    gt = splat_sequence.gt_pose(frame)
    start = _perturbed(gt, seed)
    refined = refine_pose(result.gaussians, view_of(splat_sequence, frame), start)
    assert geodesic_deg(refined.ob_in_cam[:3, :3], gt[:3, :3]) <= 0.5
    assert np.linalg.norm(refined.ob_in_cam[:3, 3] - gt[:3, 3]) <= 1e-3
    assert refined.loss < refined.initial_loss


def test_config_checks_levels_against_iterations():
    with pytest.raises(ValueError, match="equally long"):
        PoseRefineConfig(levels=(2, 1), iterations=(10,))


def test_pose_loss_is_lowest_at_the_truth_and_agrees_with_refinement(splat_sequence, first_frame_fit):
    _, result, _ = first_frame_fit
    gt = splat_sequence.gt_pose(1)
    view = view_of(splat_sequence, 1)
    at_truth = pose_loss(result.gaussians, view, gt)
    for seed in (0, 1):
        assert pose_loss(result.gaussians, view, _perturbed(gt, seed)) > 1.8 * at_truth  # measured 2.2-2.3x
    refined = refine_pose(result.gaussians, view, _perturbed(gt, 0), PoseRefineConfig(levels=(1,), iterations=(3,)))
    assert pose_loss(result.gaussians, view, refined.ob_in_cam, PoseRefineConfig(levels=(1,), iterations=(3,))) \
        == pytest.approx(refined.loss, rel=1e-4)
