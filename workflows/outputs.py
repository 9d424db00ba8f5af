"""Run-folder outputs built from the store: poses, keyframes, the keyframe-TSDF mesh, timings."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gtr.metrics.report import write_pose_folder
from gtr.results import flag_names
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
    timings = store.group["results/timings_ms"]
    per_stage = {name: float(np.nanmedian(timings[name][...])) for name, _ in timings.arrays()}
    return {"keyframes": int(len(keyframes)), "flags": counts, "median_ms": per_stage}
