"""Run-folder outputs built from the store: poses, keyframes, the keyframe-TSDF mesh, timings."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from gtr.metrics.evaluation import write_pose_folder
from gtr.results import FLAG_NAMES, flag_names
from storage.store import RunStore


def write_pose_outputs(store_path: str, out_dir: str) -> dict:
    """``ob_in_cam/<id>.txt`` for every frame and ``keyframes.txt``; returns a tracking summary."""
    store = RunStore.open(store_path, mode="r")
    out = Path(out_dir)
    poses = store.poses()
    if not np.all(np.isfinite(poses)):
        raise RuntimeError(f"{store.path}: some frames have no pose; tracking did not finish")
    write_pose_folder(out / "ob_in_cam", store.frame_ids, poses)
    keyframes = store.keyframes()
    (out / "keyframes.txt").write_text("".join(f"{store.frame_ids[i]}\n" for i in keyframes))
    flags = store.group["results/flags"][...]
    counts: dict[str, int] = {}
    for value in flags:
        for name in flag_names(int(value)):
            counts[name] = counts.get(name, 0) + 1
    write_frame_table(out / "frames.csv", store)
    write_tum_trajectory(out / "trajectory_tum.txt", store.frame_ids, poses)
    gt = store.gt_poses()
    if gt is not None:
        write_tum_trajectory(out / "gt_tum.txt", store.frame_ids, gt)
    write_mask_folders(out, store)
    timings = store.group["results/timings_ms"]
    per_stage = {name: float(np.nanmedian(timings[name][...])) for name, _ in timings.arrays()}
    return {"keyframes": int(len(keyframes)), "flags": counts, "median_ms": per_stage}


def write_mask_folders(out: Path, store: RunStore) -> None:
    """``masks_used/<id>.png`` (the object mask tracking used, given or propagated; 255 = object) for
    every frame, and ``masks_occluder/<id>.png`` (255 = in front of the object) when an occluder was seen."""
    results = store.group["results"]
    folders = [("masks_used", results["mask"])]
    if "occluder" in results:
        folders.append(("masks_occluder", results["occluder"]))
    for name, array in folders:
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        for i, frame_id in enumerate(store.frame_ids):
            cv2.imwrite(str(folder / f"{frame_id}.png"), np.asarray(array[i], np.uint8) * 255,
                        [cv2.IMWRITE_PNG_COMPRESSION, 1])


def write_frame_table(path: Path, store: RunStore) -> None:
    """``frames.csv``: one row per frame — id, keyframe, confidence, the flags as 0/1 columns, and the
    appearance and geometric complexity — so a trustworthy pose can be told from a guess."""
    results = store.group["results"]
    keyframe = np.asarray(results["keyframe"][...]).astype(bool)
    flags = np.asarray(results["flags"][...]).astype(int)
    n = len(flags)
    confidence = np.asarray(results["confidence"][...]) if "confidence" in results else np.full(n, np.nan)
    appearance = np.asarray(results["appearance_complexity"][...])
    geometric = np.asarray(results["geometric_complexity"][...])
    names = list(FLAG_NAMES.values())
    lines = [",".join(["frame", "keyframe", "confidence", *names, "appearance_complexity", "geometric_complexity"])]
    for i, frame_id in enumerate(store.frame_ids):
        bits = [str(int(bool(flags[i] & bit))) for bit in FLAG_NAMES]
        lines.append(",".join([frame_id, str(int(keyframe[i])), _number(confidence[i]), *bits,
                               _number(appearance[i]), _number(geometric[i])]))
    path.write_text("\n".join(lines) + "\n")


def write_tum_trajectory(path: Path, frame_ids: list[str], poses: np.ndarray, fps: float = 30.0) -> None:
    """The object-in-camera poses as a TUM trajectory (``timestamp tx ty tz qx qy qz qw``, metres; what
    ``evo_traj tum`` / ``evo_ape tum`` read). The folder layout has no timestamps: a frame's is its index
    / ``fps`` seconds (numeric frame ids keep their own gaps)."""
    numeric = all(f.isdigit() for f in frame_ids)
    stamps = np.array([int(f) for f in frame_ids] if numeric else range(len(frame_ids)), np.float64) / fps
    quaternions = Rotation.from_matrix(np.asarray(poses)[:, :3, :3]).as_quat()  # x, y, z, w
    lines = ["# gtr object-in-camera poses (OpenCV camera): timestamp tx ty tz qx qy qz qw"]
    for stamp, pose, quat in zip(stamps, poses, quaternions):
        lines.append(" ".join(f"{v:.9f}" for v in (stamp, *pose[:3, 3], *quat)))
    path.write_text("\n".join(lines) + "\n")


def _number(value: float) -> str:
    return "" if not np.isfinite(value) else f"{value:.4f}"
