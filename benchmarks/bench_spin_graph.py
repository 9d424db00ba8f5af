"""Benchmark: the offline spin graph alone, two settings on the same tracks (issue 15).

    .venv/bin/python benchmarks/bench_spin_graph.py --seeds 1000-1011 [--objects can,bottle,spray] \
        [--noise none,real] [--occluder none,hand] [--family stripes,...] \
        [--base spin.band_pass_pairs=false] [--new ""] [--out runs/spin_graph]

Each randomised sequence (``synth.variety=random``, 120 frames; generated once under OUT/data) is tracked
once with ``spin=off`` by this tree's tracker and its poses, flags, keyframes and masks are kept under
OUT/tracks (a rerun reads them: the tracker is deterministic and the graph is what is compared). The
spin graph then runs on those keyframes twice, with the defaults plus ``--base`` overrides and with the
defaults plus ``--new`` overrides, in this process. Prints per sequence the tracker's mean rotation
error, each setting's (first frame aligned) and the setting-``new`` graph's decline reason or which
strips it used, then per class and noise level (and occluder) median / p90 / worst and how many sequences moved by
more than 0.5° either way. Seeds 1000–1011 are the development split, 2000–2011 the held-out one
(``workflows.heldout``): tune on the first only. ``--family`` keeps the sequences whose drawn print is of
those families (``gtr.synth.variants.random_print_family``), e.g. the banded development cans
``--objects can --family stripes --seeds 1000-1049``.
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gtr.io.sequence import open_sequence  # noqa: E402
from gtr.metrics.evaluation import load_gt_mesh, model_points  # noqa: E402
from gtr.metrics.pose import evaluate_poses  # noqa: E402
from gtr.pgo.spin import optimise_spin_over, spin_unmeasured, spin_view  # noqa: E402
from gtr.synth.generate import SynthSpec, generate_sequence  # noqa: E402
from gtr.synth.variants import random_print_family  # noqa: E402
from workflows.heldout import _reexpress, composed_config, track_sequence  # noqa: E402
from bench_same_poses import parse_seeds  # noqa: E402  (this script's folder is on sys.path)


def _tracked(obj: str, noise: str, seed: int, out: Path, occluder: str = "none") -> dict:
    """The ``spin=off`` track of one sequence (``occluder``: none or hand), from OUT/tracks or tracked now."""
    name = f"{obj}_{noise}_s{seed}" if occluder == "none" else f"{obj}_{noise}_{occluder}_s{seed}"
    cached = out / "tracks" / f"{name}.pkl"
    if cached.is_file():
        return pickle.loads(cached.read_bytes())
    data = out / "data" / name
    if not (data / "synth.json").is_file():
        generate_sequence(SynthSpec(object=obj, frames=120, noise=noise, seed=seed, variety="random",
                                    occluder=occluder), str(data), progress=False)
    track = track_sequence(open_sequence(str(data)), composed_config(["spin=off"]))
    track["data"] = str(data)
    cached.parent.mkdir(parents=True, exist_ok=True)
    cached.write_bytes(pickle.dumps(track))
    return track


def _graph(track: dict, overrides: list[str]) -> tuple[float, str, float]:
    """(mean rotation error °, decline reason or the strips used, seconds) of the spin graph on ``track``."""
    config = composed_config(overrides)
    seq = open_sequence(track["data"], check_images=False)
    poses, flags, keyframes, masks = list(track["poses"]), track["flags"], track["keyframes"], track["masks"]
    start = time.perf_counter()
    found = optimise_spin_over(
        keyframes, [spin_unmeasured(int(flags[i]), config.spin) for i in keyframes],
        lambda i, low: spin_view(i, seq.rgb(i), seq.depth_m(i), masks[i], poses[i], low), seq.K, config.spin)
    seconds = time.perf_counter() - start
    if found.poses:
        poses = _reexpress(poses, keyframes, found.poses)
    used = found.declined or f"{found.strips} strips"
    return _rotation_error(poses, seq), used, seconds


def _rotation_error(poses: list[np.ndarray], seq) -> float:
    """Mean rotation error (degrees, first frame aligned) of ``poses`` against ``seq``'s ground truth."""
    points = model_points(seq, load_gt_mesh(seq.gt_mesh_path))
    return float(evaluate_poses(np.stack(poses), seq.gt_poses(), points).summary()["R_err_deg"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="1000-1011")
    parser.add_argument("--objects", default="can,bottle,spray")
    parser.add_argument("--noise", default="none,real")
    parser.add_argument("--occluder", default="none", help="none, hand or none,hand")
    parser.add_argument("--family", default="", help="only prints of these families (comma list; default: all)")
    parser.add_argument("--base", default="spin.band_pass_pairs=false", help="overrides of the base setting")
    parser.add_argument("--new", default="", help="overrides of the new setting (default: the defaults)")
    parser.add_argument("--out", type=Path, default=REPO / "runs" / "spin_graph")
    parser.add_argument("--tracks-only", action="store_true",
                        help="only track and cache the sequences (OUT/tracks), no graph: prepare a split once")
    args = parser.parse_args()
    base, new = args.base.split(), args.new.split()
    rows = []
    families = set(args.family.split(",")) - {""}
    print("| sequence | print | tracker R° | base R° | new R° | new graph |\n|---|---|---|---|---|---|", flush=True)
    for seed in parse_seeds(args.seeds):
        for noise, occluder in [(n, o) for n in args.noise.split(",") for o in args.occluder.split(",")]:
            for obj in args.objects.split(","):
                family = random_print_family(obj, seed)
                if families and family not in families:
                    continue
                track = _tracked(obj, noise, seed, args.out, occluder)
                tracker = _rotation_error(list(track["poses"]), open_sequence(track["data"], check_images=False))
                if args.tracks_only:
                    print(f"| {Path(track['data']).name} | {family} | {tracker:.2f} | | | not run |", flush=True)
                    continue
                r_base, _, _ = _graph(track, base)
                r_new, used, _ = _graph(track, new)
                label = noise if occluder == "none" else f"{noise}, {occluder}"
                rows.append((obj, label, r_base, r_new))
                print(f"| {Path(track['data']).name} | {family} | {tracker:.2f} | {r_base:.2f} | {r_new:.2f} | {used} |",
                      flush=True)
    groups = defaultdict(list)
    for obj, noise, r_base, r_new in rows:
        groups[(obj, noise)].append((r_base, r_new))
    print("\n| class | noise | n | base R° median / p90 / worst | new R° median / p90 / worst | better / worse |")
    print("|---|---|---|---|---|---|")
    for (obj, noise), values in sorted(groups.items()):
        b, n = np.array(values).T

        def stats(a: np.ndarray) -> str:
            return f"{np.median(a):.2f} / {np.percentile(a, 90):.2f} / {a.max():.2f}"

        print(f"| {obj} | {noise} | {len(b)} | {stats(b)} | {stats(n)} | "
              f"{int((n < b - 0.5).sum())} / {int((n > b + 0.5).sum())} |")


if __name__ == "__main__":
    main()
