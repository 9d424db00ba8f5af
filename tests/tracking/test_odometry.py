"""The open3d odometry baseline follows a short, slow synthetic turn (it is the benchmark's reference)."""

from __future__ import annotations

import numpy as np

from gtr.metrics.pose import evaluate_poses
from gtr.tracking.odometry import IcpBaseline, OdometryBaseline


def test_odometry_baseline_tracks_a_slow_box(box_sequence):
    seq = box_sequence
    odometry = OdometryBaseline(seq.K, seq.width, seq.height)
    poses = np.stack([odometry.step(seq.rgb(i), seq.depth_m(i), seq.mask(i)) for i in range(len(seq))])
    metrics = evaluate_poses(poses, seq.gt_poses(), np.random.default_rng(0).uniform(-0.08, 0.08, (300, 3)))
    assert metrics.R_err_deg < 3.0 and metrics.T_err_mm < 10.0, metrics


def test_icp_baseline_tracks_a_slow_box(box_sequence):
    seq = box_sequence
    icp = IcpBaseline(seq.K)
    poses = np.stack([icp.step(seq.rgb(i), seq.depth_m(i), seq.mask(i)) for i in range(len(seq))])
    metrics = evaluate_poses(poses, seq.gt_poses(), np.random.default_rng(0).uniform(-0.08, 0.08, (300, 3)))
    assert metrics.R_err_deg < 1.5 and metrics.T_err_mm < 5.0, metrics
