"""``gtr bench``: generate the six synthetic sequences, run the configs as one Hydra multirun,
run the open3d odometry baseline, evaluate, and print the paper-style table.

    gtr bench --out bench [--objects box,can,...] [--noise none,real] [--frames 120] [--seeds 0,1,2]
              [--sweep tracker=auto,points --sweep refine.refine_all_frames=true,false]

With several seeds (a different print, texture and noise draw per seed) every table is printed per seed
and then as the mean over the seeds: differences at the noise floor show whether they hold.

``--split dev|heldout`` runs the randomised protocol instead (``workflows/heldout.py``): objects, prints
and scenes drawn per seed, development and held-out seeds, two baselines, per-class percentiles.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

from gtr.io.sequence import open_sequence
from gtr.geometry import geodesic_deg
from gtr.metrics.pose import align_first_frame, evaluate_poses
from gtr.metrics.evaluation import load_gt_mesh, model_points
from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.synth.objects import PROCEDURAL_OBJECTS
from gtr.tracking.odometry import OdometryBaseline
from workflows import heldout

BASELINE = "open3d RGB-D odometry (frame-to-frame)"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gtr bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("bench"))
    p.add_argument("--objects", default=",".join(PROCEDURAL_OBJECTS))
    p.add_argument("--noise", default="none,real")
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--seeds", "--seed", dest="seeds", default="0",
                   help="generator seed(s), comma-separated (tables per seed and their mean)")
    p.add_argument("--sweep", action="append", default=[],
                   help="a Hydra sweep override, e.g. tracker=auto,points (repeatable)")
    p.add_argument("--ycb-dir", default=os.environ.get("GTR_YCB_DIR", "../shared/data/ycb"),
                   help="folder of the YCB meshes, for --objects ycb:NAME (default $GTR_YCB_DIR or ../shared/data/ycb)")
    p.add_argument("--no-baseline", action="store_true")
    p.add_argument("--collect-only", action="store_true",
                   help="re-tabulate the runs already under OUT/runs (no generation, no tracking)")
    heldout.add_arguments(p)
    return p


def sequence_name(name: str, noise: str, seed: int = 0) -> str:
    """The folder name of one generated sequence (``ycb:TomatoSoupCan`` → ``ycb-TomatoSoupCan_none``;
    seeds other than 0 add ``_seed<k>``)."""
    return f"{name.replace(':', '-')}_{noise}" + (f"_seed{seed}" if seed else "")


def seed_list(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in str(text).split(",")]
    except ValueError:
        raise SystemExit(f"gtr bench: error: --seeds must be comma-separated integers. Got {text!r}") from None
    return list(dict.fromkeys(seeds))


def generate(args: argparse.Namespace) -> list[Path]:
    sequences = []
    for seed in seed_list(args.seeds):
        for noise in args.noise.split(","):
            for name in args.objects.split(","):
                folder = args.out / "data" / sequence_name(name, noise, seed)
                if not (folder / "synth.json").is_file():
                    generate_sequence(SynthSpec(object=name, frames=args.frames, noise=noise, seed=seed,
                                                ycb_dir=args.ycb_dir), folder, progress=False)
                sequences.append(folder.resolve())
    return sequences


FIXED = ("progress=false", "recon.texture.size_px=0")  # every bench run: no bars, no textured mesh (not scored)


def run_multirun(args: argparse.Namespace, sequences: list[Path]) -> Path:
    """Every (sequence x config) run into OUT/runs/k: one Hydra multirun in one process, or — with
    ``--jobs N`` or ``--address`` — ``gtr batch`` (Ray jobs of 1 CPU each; failed jobs are left out)."""
    sweep_dir = (args.out / "runs").resolve()
    inputs = "input=" + ",".join(str(s) for s in sequences)
    if args.jobs > 1 or args.address:
        where = ["--address", args.address] if args.address else ["--num-cpus", str(args.jobs)]
        command = [sys.executable, "-m", "workflows.cli", "batch", "--out", str(sweep_dir), *where, inputs,
                   *args.sweep, *FIXED]
        print("running:", " ".join(command), flush=True)
        subprocess.run(command, check=False)  # its summary names any failed job; the table shows the others
        return sweep_dir
    command = [sys.executable, "-m", "workflows.cli", "-m", inputs, *args.sweep, *FIXED,
               f"hydra.sweep.dir={sweep_dir}"]
    print("running:", " ".join(command), flush=True)
    subprocess.run(command, check=True)
    return sweep_dir


def baseline(sequence: Path) -> dict:
    seq = open_sequence(sequence, check_images=False)
    odometry = OdometryBaseline(seq.K, seq.width, seq.height)
    start = time.perf_counter()
    poses = np.stack([odometry.step(seq.rgb(i), seq.depth_m(i), seq.mask(i)) for i in range(len(seq))])
    seconds = time.perf_counter() - start
    gt_mesh = load_gt_mesh(seq.gt_mesh_path)
    metrics = evaluate_poses(poses, seq.gt_poses(), model_points(seq, gt_mesh)).summary()
    metrics["fps"] = len(seq) / seconds
    return metrics


def collect(sweep_dir: Path) -> list[dict]:
    rows = []
    for job in sorted(sweep_dir.iterdir(), key=lambda p: int(p.name) if p.name.isdigit() else -1):
        metrics_path = job / "metrics.json"
        if not job.name.isdigit() or not metrics_path.is_file():
            continue
        overrides = yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text())
        sequence = Path(next(o.split("=", 1)[1] for o in overrides if o.startswith("input=")))
        config = " ".join(o for o in overrides if not o.startswith(("input=", *(f.split("=")[0] + "=" for f in FIXED))))
        metrics = json.loads(metrics_path.read_text())
        timings = json.loads((job / "timings.json").read_text())
        rows.append({"config": config or "tracker=auto refine=icp (defaults)", "sequence": sequence.name, **{
            k: metrics.get(k) for k in ("R_err_deg", "T_err_mm", "ADD_auc", "ADDS_auc", "CD_mm", "F_score")},
            "R_end_turn_deg": end_of_turn_error(job / "ob_in_cam", sequence),
            "fps": timings["stages_s"].get("track_fps"), "median_ms": timings["tracker_median_ms"],
            "stages_s": timings["stages_s"], "keyframes": timings.get("keyframes")})
    return rows


def end_of_turn_error(pose_folder: Path, sequence: Path) -> float | None:
    """Rotation error (°, first-frame aligned) at the last frame of the turntable phase, from synth.json."""
    info_path = sequence / "synth.json"
    if not info_path.is_file() or not pose_folder.is_dir():
        return None
    info = json.loads(info_path.read_text())
    frames = int(info["spec"]["frames"])
    last = max(int(round(info["trajectory"]["turn_fraction"] * frames)) - 1, 0)
    seq = open_sequence(sequence, check_images=False)
    predicted = np.stack([np.loadtxt(pose_folder / f"{frame_id}.txt") for frame_id in seq.frame_ids])
    aligned = align_first_frame(predicted, seq.gt_poses())
    return float(geodesic_deg(aligned[last][:3, :3], seq.gt_poses()[last][:3, :3]))


def _matches(rows: list[dict], config: str, name: str, noise: str, seeds: Sequence[int]) -> list[dict]:
    names = {sequence_name(name, noise, seed) for seed in seeds}
    return [r for r in rows if r["config"] == config and r["sequence"] in names]


def table(rows: list[dict], objects: list[str], noises: list[str], seeds: Sequence[int] = (0,)) -> str:
    """Markdown: one row per (config, noise), columns R / T / CD per object and the mean; with several
    ``seeds`` every figure is the mean over them."""
    lines = ["| method | noise | " + " | ".join(f"{o} R° / T mm / CD mm" for o in objects) + " | mean R° / T mm |",
             "|---|---|" + "---|" * (len(objects) + 1)]
    configs = list(dict.fromkeys(r["config"] for r in rows))
    for config in configs:
        for noise in noises:
            cells, rot, trans = [], [], []
            for name in objects:
                match = _matches(rows, config, name, noise, seeds)
                if not match:
                    cells.append("–")
                    continue
                r_err = float(np.mean([r["R_err_deg"] for r in match]))
                t_err = float(np.mean([r["T_err_mm"] for r in match]))
                rot.append(r_err)
                trans.append(t_err)
                cds = [r["CD_mm"] for r in match if r.get("CD_mm") is not None]
                cd = f"{np.mean(cds):.2f}" if cds else "–"
                cells.append(f"{r_err:.2f} / {t_err:.2f} / {cd}")
            if rot:
                label = config if config == BASELINE else f"gtr {config}"
                lines.append(f"| {label} | {noise} | " + " | ".join(cells)
                             + f" | {np.mean(rot):.2f} / {np.mean(trans):.2f} |")
    return "\n".join(lines)


def end_of_turn_table(rows: list[dict], objects: list[str], noises: list[str], seeds: Sequence[int] = (0,)) -> str:
    """Markdown: the rotation error at the end of the turntable phase per config and sequence (mean over
    ``seeds``); empty when no row has it."""
    ends = [r for r in rows if r.get("R_end_turn_deg") is not None]
    if not ends:
        return ""
    text = ("Rotation error (°) at the last frame of the turntable phase\n\n| config | "
            + " | ".join(sequence_name(o, n) for n in noises for o in objects) + " |\n|---|"
            + "---|" * (len(objects) * len(noises)) + "\n")
    for config in dict.fromkeys(r["config"] for r in ends):
        cells = []
        for n in noises:
            for o in objects:
                match = _matches(ends, config, o, n, seeds)
                cells.append(f"{np.mean([r['R_end_turn_deg'] for r in match]):.2f}" if match else "–")
        text += f"| {config} | " + " | ".join(cells) + " |\n"
    return text


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.split:
        return heldout.main(args)
    objects, noises = args.objects.split(","), args.noise.split(",")
    sequences = generate(args)
    rows = collect((args.out / "runs").resolve() if args.collect_only else run_multirun(args, sequences))
    if not args.no_baseline:
        for sequence in sequences:
            metrics = baseline(sequence)
            rows.append({"config": BASELINE, "sequence": sequence.name, **metrics, "CD_mm": None})
    seeds = seed_list(args.seeds)
    blocks = [(f"Seed {seed}\n\n" if len(seeds) > 1 else "", [seed]) for seed in seeds]
    if len(seeds) > 1:
        blocks.append((f"Mean over seeds {', '.join(map(str, seeds))}\n\n", seeds))
    parts = []
    for heading, chosen in blocks:
        ends = end_of_turn_table(rows, objects, noises, chosen)
        parts.append(heading + table(rows, objects, noises, chosen) + ("\n\n" + ends if ends else ""))
    text = "\n\n".join(parts)
    speed = [f"| {r['config']} | {r['sequence']} | {r['fps']:.1f} | " + ", ".join(
        f"{k} {v:.0f}" for k, v in sorted(r["median_ms"].items())) + " |" for r in rows if "median_ms" in r]
    report = (text + "\n\nTracking speed (frames/s over the whole sequence; median ms per frame and stage)\n\n"
              + "| config | sequence | fps | median ms |\n|---|---|---|---|\n" + "\n".join(speed))
    print(report)
    (args.out / "results.md").write_text(report + "\n")
    (args.out / "results.json").write_text(json.dumps(rows, indent=2, default=float))
    return 0
