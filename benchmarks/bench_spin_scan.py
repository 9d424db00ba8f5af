"""The spin scan alone, on development sequences: how well does one frame's 1-D scan find a symmetric
object's spin from its print, away from the tracker's feedback?

For every 4th frame k of the turn whose geometry has a blind rotation axis (cans, bottles, spray cans),
the frame is started at its ground-truth pose turned by δ ∈ {−3, −1, +1, +3}° about that axis and scanned
against keyframe samples taken at the ground-truth pose ``ref`` frames back. Reported per config:
the share of scans that answer, the mean and 90th-percentile absolute error of the answers (°), the
along-motion bias (° per scan, negative = the answer turns less than the object did: the pull of
appearance fixed to the camera toward "still"), and the mean absolute error after the scan including
the scans that kept their start.

End-to-end tracking errors of these objects are chaotic (one frame's answer changes every later one), so
the scan's own precision is measured here; the tracker's defaults come from this table and are then
checked end to end with ``gtr bench --split dev``.

    python benchmarks/bench_spin_scan.py --data runs/dev_none/data \\
        --config "before: tol=0.6 gain=0.1" --config "after: tol=0.3 gain=0.05"

Config keys: ``tol`` (static_appearance_tol), ``gain`` (spin_scan_min_gain), ``distinct``
(spin_scan_min_distinct), ``range`` (spin_scan_deg), ``ref`` (frames back to the keyframe).
Only development sequences (``gtr bench --split dev`` folders, seeds 1000–1011) are accepted: the
held-out seeds are never tuned on.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gtr.geometry import invert_pose, make_pose, rotation_about, transform_points  # noqa: E402
from gtr.io.sequence import open_sequence  # noqa: E402
from gtr.tracking.direct import (GeometricTarget, blind_rotation_axis, drop_static_samples,  # noqa: E402
                                 photometric_image, sample_target, spin_scan)
from gtr.tracking.features import to_gray  # noqa: E402
from gtr.tracking.object_model import frame_cloud  # noqa: E402
from workflows.heldout import DEV_SEEDS  # noqa: E402

DELTAS_DEG = (-3.0, -1.0, 1.0, 3.0)
DEFAULTS = {"tol": 0.6, "gain": 0.1, "distinct": 0.3, "range": 8.0, "ref": "1"}


def parse_config(text: str) -> tuple[str, dict]:
    name, _, body = text.partition(":")
    values = dict(DEFAULTS)
    for item in body.split():
        key, _, value = item.partition("=")
        if key not in DEFAULTS:
            raise SystemExit(f"bench_spin_scan: unknown config key {key!r} (known: {', '.join(DEFAULTS)})")
        values[key] = value
    return name.strip(), values


def scan_cases(seq, values: dict, frames: range) -> list[tuple[float, float | None, float]]:
    """(δ°, answer° or None, sign of the turn since the keyframe) per frame and δ."""
    gt = seq.gt_poses()
    back = int(values["ref"])
    images: dict[int, np.ndarray] = {}

    def image(i: int) -> np.ndarray:
        if i not in images:
            images[i] = photometric_image(to_gray(seq.rgb(i)))
        return images[i]

    cases = []
    for k in frames:
        if k - back < 0:
            continue
        cloud = frame_cloud(seq.depth_m(k), seq.K, seq.mask(k), 0.003)
        points = np.asarray(cloud.points)
        geometric = GeometricTarget(points, transform_points(invert_pose(gt[k]), points),
                                    np.asarray(cloud.normals) @ gt[k][:3, :3])
        axis = blind_rotation_axis(gt[k], geometric)
        if axis is None:
            continue
        direction, point = axis
        target = drop_static_samples(sample_target(image(k - back), seq.depth_m(k - back), seq.mask(k - back), seq.K,
                                                   gt[k - back]), image(k), float(values["tol"]))
        turned = float(Rotation.from_matrix(gt[k][:3, :3] @ gt[k - back][:3, :3].T).as_rotvec() @ direction)
        for delta in DELTAS_DEG:
            rot = rotation_about(direction, np.radians(delta))
            start = make_pose(rot, point - rot @ point) @ gt[k]
            _, answer = spin_scan(start, seq.K, target, image(k), axis, float(values["range"]), 0.5, 1.0,
                                  float(values["gain"]), float(values["distinct"]))
            cases.append((delta, answer, float(np.sign(turned))))
    return cases


def summarise(cases: list[tuple[float, float | None, float]]) -> dict:
    answered = [(d, a, s) for d, a, s in cases if a is not None]
    errors = np.array([a + d for d, a, _ in answered])  # a perfect answer undoes δ
    along = np.array([(a + d) * s for d, a, s in answered])
    final = np.array([(a + d) if a is not None else d for d, a, _ in cases])
    return {"n": len(cases), "answered": len(answered) / max(len(cases), 1),
            "mae": float(np.mean(np.abs(errors))) if len(errors) else float("nan"),
            "p90": float(np.percentile(np.abs(errors), 90)) if len(errors) else float("nan"),
            "bias": float(np.mean(along)) if len(along) else float("nan"),
            "final": float(np.mean(np.abs(final))) if len(final) else float("nan")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", type=Path, required=True, help="a `gtr bench --split dev` output's data/ folder")
    p.add_argument("--objects", default="can,bottle,spray")
    p.add_argument("--config", action="append", default=[], help='"name: key=value ..." (repeatable)')
    p.add_argument("--first", type=int, default=8)
    p.add_argument("--last", type=int, default=88, help="the turn ends near frame 90 of 120")
    args = p.parse_args(argv)
    configs = [parse_config(c) for c in args.config] or [("defaults", dict(DEFAULTS))]
    folders = []
    for folder in sorted(args.data.iterdir()):
        match = re.search(r"_s(\d+)$", folder.name)
        if not match or folder.name.split("_")[0] not in args.objects.split(","):
            continue
        if int(match.group(1)) not in DEV_SEEDS:
            raise SystemExit(f"bench_spin_scan: {folder} is not a development sequence (seeds "
                             f"{DEV_SEEDS[0]}–{DEV_SEEDS[-1]}): held-out seeds are never tuned on")
        folders.append(folder)
    if not folders:
        raise SystemExit(f"bench_spin_scan: no development sequences of {args.objects} under {args.data}")
    print(f"{len(folders)} sequences under {args.data}, frames {args.first}..{args.last} step 4, "
          f"δ = {DELTAS_DEG}°\n")
    print("| config | scans | answered | MAE° | p90° | along-motion bias° | MAE° after (all scans) |")
    print("|---|---|---|---|---|---|---|")
    for name, values in configs:
        cases = []
        for folder in folders:
            cases += scan_cases(open_sequence(folder, check_images=False), values, range(args.first, args.last, 4))
        s = summarise(cases)
        print(f"| {name} | {s['n']} | {s['answered']:.2f} | {s['mae']:.2f} | {s['p90']:.2f} | {s['bias']:+.3f} | "
              f"{s['final']:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
