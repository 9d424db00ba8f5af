"""Evaluate a run folder against a sequence's ground truth and write ``metrics.json``."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import trimesh

from gtr.errors import GtrError, Problem
from gtr.geometry import backproject, invert_pose, transform_points
from gtr.io.sequence import Sequence, open_sequence
from gtr.metrics.pose import evaluate_poses
from gtr.metrics.shape import evaluate_shape, sample_surface

MODEL_POINTS = 2000
log = logging.getLogger("gtr")


def read_pose_folder(folder: Path, frame_ids: list[str]) -> np.ndarray:
    """[N, 4, 4] poses from ``folder/<id>.txt``; NaN where a frame's file is missing."""
    poses = np.full((len(frame_ids), 4, 4), np.nan)
    for i, fid in enumerate(frame_ids):
        path = folder / f"{fid}.txt"
        if path.is_file():
            try:
                poses[i] = np.loadtxt(path).reshape(4, 4)
            except ValueError:
                raise GtrError([Problem(path, "is not a 4x4 pose matrix")]) from None
    return poses


def write_pose_folder(folder: Path, frame_ids: list[str], poses: np.ndarray) -> None:
    """Write one ``<id>.txt`` 4x4 pose per frame."""
    folder.mkdir(parents=True, exist_ok=True)
    for fid, pose in zip(frame_ids, poses):
        np.savetxt(folder / f"{fid}.txt", pose, fmt="%.10f")


def load_gt_mesh(path: Path | None) -> trimesh.Trimesh | None:
    """The GT mesh at ``path`` (any format trimesh reads, textured or not), or None — with one warning
    line naming the file — when it cannot be read or has no faces: pose metrics then sample frame 0's
    depth instead, and shape metrics are skipped."""
    if path is None:
        return None
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as error:  # noqa: BLE001 - any reader failure is the same for the user
        log.warning("%s: cannot read the GT mesh (%s: %s); shape metrics skipped", path, type(error).__name__,
                    str(error).splitlines()[0] if str(error) else "no detail")
        return None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        log.warning("%s: the GT mesh has no faces; shape metrics skipped", path)
        return None
    return mesh


def model_points(seq: Sequence, gt_mesh: trimesh.Trimesh | None, first_mask: np.ndarray | None = None
                 ) -> np.ndarray:
    """GT-object-frame points for ADD/ADD-S: GT mesh samples, else frame 0's masked depth in the GT frame
    (its mask: the sequence's, else ``first_mask``, the one the run used)."""
    if gt_mesh is not None:
        return sample_surface(gt_mesh, MODEL_POINTS, seed=0)
    mask = seq.mask(0) if seq.mask(0) is not None else first_mask
    if mask is None:
        raise GtrError([Problem(seq.root / "masks", "ADD needs a GT mesh or frame 0's mask; neither is there")])
    cam_points = backproject(seq.depth_m(0), seq.K, mask)
    rng = np.random.default_rng(0)
    cam_points = cam_points[rng.choice(len(cam_points), min(MODEL_POINTS, len(cam_points)), replace=False)]
    return transform_points(invert_pose(seq.gt_pose(0)), cam_points)


def evaluate_run(run_dir: str | Path, sequence: str | Path, write: bool = True) -> dict:
    """Pose metrics (and shape metrics when both meshes exist) of ``run_dir`` against ``sequence``."""
    run_dir = Path(run_dir)
    seq = open_sequence(sequence, check_images=False, first_mask_required=False)  # (a prompt's run: none)
    gt = seq.gt_poses()
    if gt is None:
        raise GtrError([Problem(seq.root / "annotated_poses", "ground-truth poses missing for some or all frames")])
    pose_dir = run_dir / "ob_in_cam"
    if not pose_dir.is_dir():
        raise GtrError([Problem(pose_dir, "missing folder of predicted poses")])
    pred = read_pose_folder(pose_dir, seq.frame_ids)
    gt_mesh = load_gt_mesh(seq.gt_mesh_path)
    metrics: dict = {"sequence": str(seq.root), "frames": len(seq)}
    prompt_mask = run_dir / "first_mask.png"  # the run's first mask came from a prompt
    first_mask = cv2.imread(str(prompt_mask), cv2.IMREAD_GRAYSCALE) > 0 if prompt_mask.is_file() else None
    poses = evaluate_poses(pred, gt, model_points(seq, gt_mesh, first_mask))
    metrics.update(poses.summary())
    mesh_path = run_dir / "mesh.ply"
    if gt_mesh is not None and mesh_path.is_file():
        mesh = trimesh.load(mesh_path, force="mesh")
        # Prediction object frame -> GT object frame, through frame 0: x_gt = G_0⁻¹ · P_0 · x_pred.
        mesh.apply_transform(invert_pose(gt[0]) @ pred[0])
        metrics.update(evaluate_shape(mesh, gt_mesh).summary())
    metrics["per_frame"] = poses.per_frame
    if write:
        (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics
