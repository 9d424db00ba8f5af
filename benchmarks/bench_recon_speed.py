"""Benchmark: the offline shape route (3DGS fit on all keyframes → icosphere RGB-D views → TSDF) under two
settings, on the same keyframes, in one run — per-stage seconds, their medians and ratio, and the mesh's
Chamfer distance / F-score against the generator's ground-truth mesh (issue 20).

    .venv/bin/python benchmarks/bench_recon_speed.py TRACK ... \
        --before "init_voxel_m=0" --after "init_voxel_m=0.002" [--repeats 1]

A TRACK is a run folder of a finished run (its ``run.zarr``: keyframes, masks and final poses, what the
``gs_fit`` stage reads; its ``metrics.json`` names the sequence) or a cached tracker run ``.pkl``
(``benchmarks/bench_spin_graph.py --tracks-only`` writes them: poses, keyframes, masks, sequence folder).
``--before`` / ``--after`` are ``GaussianReconConfig`` fields (``gtr/recon/gaussian_mesh.py``) as
``key=value`` pairs over its defaults; the two run alternately on each track (before first on even
repeats, after first on odd ones), single process, torch on 2 threads. The mesh is brought into the
ground-truth object frame through frame 0 (as ``gtr eval`` does).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gtr.geometry import invert_pose  # noqa: E402
from gtr.io.sequence import open_sequence  # noqa: E402
from gtr.metrics.evaluation import load_gt_mesh  # noqa: E402
from gtr.metrics.shape import evaluate_shape  # noqa: E402
from gtr.recon.gaussian_mesh import GaussianReconConfig, fit_keyframe_gaussians, gaussian_mesh_inputs  # noqa: E402
from gtr.recon.tsdf import TsdfConfig, fuse_tsdf  # noqa: E402
from gtr.splat.fit import View, masked_psnr  # noqa: E402
from gtr.splat.render import render as render_view  # noqa: E402
from storage.store import RunStore  # noqa: E402
from workflows.reconstruct import _keyframes as stored_keyframes  # noqa: E402

STAGES = ("fit_s", "views_s", "tsdf_s", "total_s")


def parse_settings(text: str) -> GaussianReconConfig:
    """``"key=value key=value"`` over :class:`GaussianReconConfig`'s defaults (values typed by the field)."""
    fields = {f.name: f for f in dataclasses.fields(GaussianReconConfig)}
    values = {}
    for item in text.split():
        key, _, raw = item.partition("=")
        if key not in fields:
            raise SystemExit(f"bench_recon_speed: {key!r} is no GaussianReconConfig field ({', '.join(fields)})")
        kind = type(getattr(GaussianReconConfig(), key))
        values[key] = (raw.lower() in ("1", "true", "yes")) if kind is bool else kind(raw)
    return GaussianReconConfig(**values)


def load_keyframes(path: Path) -> tuple:
    """(sequence, keyframes [(rgb, depth_m, mask, ob_in_cam)], frame 0's pose) of a cached track or a run
    folder (its ``run.zarr``: the keyframes, masks and final poses the ``gs_fit`` stage reads)."""
    if path.is_dir():
        store = RunStore.open(str(path / "run.zarr"), mode="r")
        seq = open_sequence(json.loads((path / "metrics.json").read_text())["sequence"], check_images=False)
        return seq, stored_keyframes(store), store.mask_and_pose(0)[1]
    track = pickle.load(open(path, "rb"))
    data = track.get("data") or path.parent.parent / "data" / path.stem   # OUT/tracks/X.pkl -> OUT/data/X
    seq = open_sequence(str(data), check_images=False)
    keyframes = sorted({int(i) for i in track["keyframes"]})
    frames = [(seq.rgb(i), seq.depth_m(i), np.asarray(track["masks"][i]), np.asarray(track["poses"][i]))
              for i in keyframes]
    return seq, frames, np.asarray(track["poses"][0])


def keyframe_psnr(gaussians, frames: list, K: np.ndarray, config: GaussianReconConfig, every: int = 10) -> float:
    """Median masked PSNR (dB) of the fitted Gaussians rendered at every ``every``-th keyframe's pose, at
    the fit's resolution, against that keyframe's colour."""
    values = []
    with torch.no_grad():
        for rgb, depth, mask, pose in frames[::every]:
            view = View.from_numpy(rgb, depth, mask, K, pose).downscaled(config.fit_downscale)
            values.append(masked_psnr(render_view(gaussians, view.ob_in_cam, view.K, view.crop, config.render),
                                      view))
    return float(np.median(values))


def run_once(frames: list, K: np.ndarray, config: GaussianReconConfig, gt_mesh, to_gt: np.ndarray) -> dict:
    """Seconds per stage and the mesh's shape metrics for one setting."""
    start = time.perf_counter()
    gaussians = fit_keyframe_gaussians(frames, K, config)
    fitted = time.perf_counter()
    views, view_K = gaussian_mesh_inputs(gaussians, config, False, frames, K)
    rendered = time.perf_counter()
    mesh = fuse_tsdf(views, view_K, TsdfConfig())
    fused = time.perf_counter()
    row = {"fit_s": fitted - start, "views_s": rendered - fitted, "tsdf_s": fused - rendered,
           "total_s": fused - start, "gaussians": len(gaussians), "views": len(views),
           "PSNR_dB": keyframe_psnr(gaussians, frames, K, config)}
    if gt_mesh is not None and len(mesh.faces):
        mesh.apply_transform(to_gt)
        shape = evaluate_shape(mesh, gt_mesh)
        row.update(CD_mm=shape.chamfer_mm, F=shape.f_score)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("tracks", nargs="+", type=Path)
    parser.add_argument("--before", default="", help="GaussianReconConfig overrides of the previous settings")
    parser.add_argument("--after", default="", help="GaussianReconConfig overrides of the new settings")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(2)
    settings = {"before": parse_settings(args.before), "after": parse_settings(args.after)}
    rows: dict[str, list[dict]] = {"before": [], "after": []}
    print(f"before: {args.before or '(defaults)'}\nafter:  {args.after or '(defaults)'}\n")
    print("| track | setting | keyframes | Gaussians | fit s | views s | TSDF s | total s | CD mm | F@5mm | PSNR dB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for path in args.tracks:
        seq, frames, first_pose = load_keyframes(path)
        label = f"{seq.root.name} (run {path.name})" if path.is_dir() else path.stem
        to_gt = invert_pose(seq.gt_poses()[0]) @ first_pose
        gt_mesh = load_gt_mesh(seq.gt_mesh_path)
        for repeat in range(args.repeats):
            order = ("before", "after") if repeat % 2 == 0 else ("after", "before")
            for name in order:
                row = run_once(frames, seq.K, settings[name], gt_mesh, to_gt)
                row["track"] = label
                rows[name].append(row)
                print(f"| {label} | {name} | {len(frames)} | {row['gaussians']} | {row['fit_s']:.1f} | "
                      f"{row['views_s']:.1f} | {row['tsdf_s']:.1f} | {row['total_s']:.1f} | "
                      f"{row.get('CD_mm', float('nan')):.3f} | {row.get('F', float('nan')):.3f} | "
                      f"{row['PSNR_dB']:.2f} |", flush=True)
    print("\n| stage | before median | after median | ratio before / after |")
    print("|---|---|---|---|")
    for stage in STAGES + ("CD_mm", "PSNR_dB"):
        before = statistics.median(r[stage] for r in rows["before"] if stage in r)
        after = statistics.median(r[stage] for r in rows["after"] if stage in r)
        print(f"| {stage} | {before:.3f} | {after:.3f} | {before / max(after, 1e-9):.2f} |")
    worst = max(r["CD_mm"] - b["CD_mm"] for r, b in zip(rows["after"], rows["before"]) if "CD_mm" in r and "CD_mm" in b)
    print(f"\nlargest per-track CD increase (after - before): {worst:+.3f} mm")


if __name__ == "__main__":
    main()
