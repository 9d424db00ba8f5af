"""Benchmark: the first mask from a box or a point prompt (`gtr.prompt_mask`, issue 19).

    .venv/bin/python benchmarks/bench_prompt_mask.py [--seeds 3000 3001 3002] [--track SEQ ...]

1. Mask quality: for every class of the generator, at the default setting (``variety=classic``, noise
   free) and a noisy one (``variety=random``, ``noise=real``: randomised print, table, cast shadows, sensor
   noise), 640x480, frame 0 of each seed: IoU with the generator's first mask of the mask made from a box
   (the true mask's bounding box grown by ``--margin`` px, as a user would draw it) and from a point (the
   true mask's median pixel).
2. Tracking (``--track``, sequence folders with GT): each sequence tracked twice with only a first mask
   (``first_mask_only``, the rest propagated, as a user without masks runs it) — once from the generator's
   first mask, once from the box prompt's — mean rotation error (°), translation error (mm), the
   difference, and the keyframe-TSDF mesh's Chamfer distance (mm).
Prints two markdown tables.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gtr.io.sequence import open_sequence  # noqa: E402
from gtr.prompt_mask import MaskPrompt, mask_from_prompt  # noqa: E402
from gtr.synth.generate import SynthSpec, generate_sequence  # noqa: E402

CLASSES = ("box", "can", "bottle", "spray", "drill", "dino")
SETTINGS = {"default (classic, noise-free)": ("classic", "none"), "noisy (random, noise=real)": ("random", "real")}


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def prompts_for(truth: np.ndarray, margin: int) -> tuple[MaskPrompt, MaskPrompt]:
    ys, xs = np.nonzero(truth)
    height, width = truth.shape
    box = (max(int(xs.min()) - margin, 0), max(int(ys.min()) - margin, 0),
           min(int(xs.max()) + 1 + margin, width), min(int(ys.max()) + 1 + margin, height))
    return MaskPrompt("box", box), MaskPrompt("point", (int(np.median(xs)), int(np.median(ys))))


def mask_table(seeds: list[int], margin: int, work: Path) -> None:
    print("\n| setting | class | n | box IoU median / worst | point IoU median / worst |\n|---|---|---|---|---|")
    for label, (variety, noise) in SETTINGS.items():
        for name in CLASSES:
            box_iou, point_iou = [], []
            for seed in seeds:
                spec = SynthSpec(object=name, frames=2, seed=seed, noise=noise, variety=variety)
                seq = open_sequence(generate_sequence(spec, work / f"{name}_{variety}_{seed}", progress=False))
                truth = seq.mask(0)
                box, point = prompts_for(truth, margin)
                box_iou.append(iou(mask_from_prompt(seq.rgb(0), seq.depth_m(0), seq.K, box), truth))
                point_iou.append(iou(mask_from_prompt(seq.rgb(0), seq.depth_m(0), seq.K, point), truth))
            print(f"| {label} | {name} | {len(seeds)} | {np.median(box_iou):.3f} / {min(box_iou):.3f} | "
                  f"{np.median(point_iou):.3f} / {min(point_iou):.3f} |", flush=True)


def track_table(sequences: list[Path], margin: int) -> None:
    from workflows.heldout import composed_config, evaluate_case, track_sequence

    print("\n| sequence | R° from the true mask | from the box | Δ R° | T mm from the true mask | from the box | "
          "CD mm from the true mask | from the box |\n|---|---|---|---|---|---|---|---|")
    for path in sequences:
        seq = open_sequence(path, check_images=False)
        truth = seq.mask(0)
        found = mask_from_prompt(seq.rgb(0), seq.depth_m(0), seq.K, prompts_for(truth, margin)[0])
        rows = []
        for first in (None, found):
            tracked = track_sequence(seq, composed_config([]), first_mask_only=True, first_mask=first)
            rows.append(evaluate_case(seq, tracked["poses"], tracked["keyframes"], tracked["masks"]))
        print(f"| {path.name} (IoU {iou(found, truth):.3f}) | {rows[0]['R_err_deg']:.2f} | {rows[1]['R_err_deg']:.2f} | "
              f"{rows[1]['R_err_deg'] - rows[0]['R_err_deg']:+.2f} | {rows[0]['T_err_mm']:.2f} | "
              f"{rows[1]['T_err_mm']:.2f} | {rows[0]['CD_mm']:.2f} | {rows[1]['CD_mm']:.2f} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[3000, 3001, 3002])
    parser.add_argument("--margin", type=int, default=12, help="pixels the box lies outside the true mask")
    parser.add_argument("--track", type=Path, nargs="*", default=[], help="sequence folders to track both ways")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as work:
        mask_table(args.seeds, args.margin, Path(work))
    if args.track:
        track_table(args.track, args.margin)


if __name__ == "__main__":
    main()
