"""Benchmark: do two revisions of gtr track the same frames to the same poses? (issue 18, "behaviour unchanged")

    .venv/bin/python benchmarks/bench_same_poses.py --base 21fa241 [--new REV] --cases bench,dev \
        [--seeds 1000,1001] [--objects box,can,...] [--noise none,real] [--frames 120] [--out runs/same_poses]

``--base`` (and ``--new``, default: this working tree, uncommitted changes included) is checked out into a
git worktree under OUT and tracks every case in a process of its own (this venv's Python, that tree first
on ``sys.path``), with the defaults plus ``--overrides``. Cases: ``bench`` = the classic generator's
sequences (seed 0) of ``gtr bench``; ``dev`` / ``heldout`` = the randomised protocol's sequences of the
given seeds. Sequences are generated once under OUT/data (by this tree's generator). Prints, per case, the
largest pose difference (rotation °, translation mm), each revision's mean rotation / translation
error against the ground truth (first frame aligned) and its frames/s, then how many cases agree to
1e-6° and 1e-6 mm and the median speed ratio. A git revision's poses are kept per case under
OUT/poses, so a stopped run resumes where it was (``--seeds 1000-1011`` names a range); the working
tree's are always re-tracked, and cases read from that cache are left out of the speed ratio.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
OBJECTS = ("box", "can", "bottle", "spray", "drill", "dino")


def _cases(args) -> list[dict]:
    cases = []
    for kind in args.cases.split(","):
        seeds = [0] if kind == "bench" else parse_seeds(args.seeds)
        for seed in seeds:
            for noise in args.noise.split(","):
                for obj in args.objects.split(","):
                    variety = "classic" if kind == "bench" else "random"
                    name = f"{kind}_{obj}_{noise}_s{seed}"
                    cases.append({"name": name, "object": obj, "noise": noise, "seed": seed, "variety": variety,
                                  "data": str(args.out / "data" / f"{name}_f{args.frames}")})
    return cases


def parse_seeds(text: str) -> list[int]:
    """``1000,1001`` or ``1000-1011`` (inclusive) or a mix."""
    seeds = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        seeds += list(range(int(low), int(high or low) + 1))
    return seeds


def _generate(cases: list[dict], frames: int) -> None:
    from gtr.synth.generate import SynthSpec, generate_sequence

    for case in cases:
        if not (Path(case["data"]) / "synth.json").is_file():
            generate_sequence(SynthSpec(object=case["object"], frames=frames, noise=case["noise"], seed=case["seed"],
                                        variety=case["variety"]), case["data"], progress=False)


def _track(root: Path, cases_file: Path, out_file: Path, overrides: list[str], cache: Path | None = None) -> None:
    """(in the revision's own process) track every case with the tree at ``root``; poses to ``out_file``.
    ``cache``: a folder of one revision's per-case poses (``<case>.npz``) reused where present and written
    after each case, so a long comparison can be stopped and resumed (a git revision's code cannot change)."""
    sys.path.insert(0, str(root))
    import gtr
    from gtr.io.sequence import open_sequence
    from workflows.heldout import composed_config, track_sequence

    if not Path(gtr.__file__).resolve().is_relative_to(root.resolve()):
        raise SystemExit(f"{root}: imported gtr from {gtr.__file__}, not from the revision's tree")
    config = composed_config(overrides)
    poses = {}
    for case in json.loads(cases_file.read_text()):
        cached = None if cache is None else cache / f"{case['name']}.npz"
        if cached is not None and cached.is_file():
            with np.load(cached) as found:
                poses[case["name"]], poses[f"{case['name']}__fps"] = found["poses"], found["fps"]
            poses[f"{case['name']}__cached"] = np.float64(1.0)
            print(f"  {root.name}: {case['name']} cached", flush=True)
            continue
        start = time.perf_counter()
        tracked = track_sequence(open_sequence(case["data"], check_images=False), config)
        poses[case["name"]], poses[f"{case['name']}__fps"] = tracked["poses"], np.float64(tracked["fps"])
        if cached is not None:
            cache.mkdir(parents=True, exist_ok=True)
            np.savez(cached.with_suffix(".part.npz"), poses=tracked["poses"], fps=np.float64(tracked["fps"]))
            cached.with_suffix(".part.npz").replace(cached)
        print(f"  {root.name}: {case['name']} {time.perf_counter() - start:.0f} s", flush=True)
    np.savez(out_file, **poses)


def _checkout(rev: str, out: Path) -> Path:
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short=12", rev], check=True, capture_output=True,
                         text=True).stdout.strip()
    tree = out / f"rev_{sha}"
    if not tree.is_dir():
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tree), sha], check=True,
                       capture_output=True)
    return tree


def _digest(overrides: list[str], frames: int) -> str:
    """A suffix naming the settings a revision's cached poses were tracked under."""
    import hashlib

    return "_" + hashlib.sha1(json.dumps([sorted(overrides), frames]).encode()).hexdigest()[:8]


def _errors(poses: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    from gtr.metrics.pose import align_first_frame, rotation_errors_deg, translation_errors_mm

    aligned = align_first_frame(poses, gt)
    return float(rotation_errors_deg(aligned, gt).mean()), float(translation_errors_mm(aligned, gt).mean())


def _difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Largest rotation (°, from the skew part: exact near 0) and translation (mm) difference over frames."""
    relative = np.transpose(a[:, :3, :3], (0, 2, 1)) @ b[:, :3, :3]
    skew = (relative - np.transpose(relative, (0, 2, 1))) / 2
    small = np.degrees(np.arcsin(np.clip(np.linalg.norm(skew, axis=(1, 2)) / np.sqrt(2), 0, 1)))
    large = np.degrees(np.arccos(np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    return float(np.where(large > 45, large, small).max()), float(np.abs(a[:, :3, 3] - b[:, :3, 3]).max() * 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", help="git revision to compare against (required)")
    parser.add_argument("--new", default=None, help="git revision (default: this working tree)")
    parser.add_argument("--cases", default="bench", help="bench, dev, heldout or a comma list")
    parser.add_argument("--seeds", default="1000,1001", help="seeds of the dev / heldout cases")
    parser.add_argument("--objects", default=",".join(OBJECTS))
    parser.add_argument("--noise", default="none,real")
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--overrides", nargs="*", default=[], help="config overrides for both, e.g. pgo=on")
    parser.add_argument("--out", type=Path, default=REPO / "runs" / "same_poses")
    parser.add_argument("--track", nargs=3, metavar=("ROOT", "CASES", "OUT"), help=argparse.SUPPRESS)
    parser.add_argument("--cache", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.track:
        _track(Path(args.track[0]), Path(args.track[1]), Path(args.track[2]), args.overrides, args.cache)
        return
    if not args.base:
        parser.error("--base REV is required")
    args.out = args.out.resolve()
    args.out.mkdir(parents=True, exist_ok=True)
    cases = _cases(args)
    _generate(cases, args.frames)
    cases_file = args.out / "cases.json"
    cases_file.write_text(json.dumps(cases))
    results = []
    for label, rev in (("base", args.base), ("new", args.new)):
        tree = _checkout(rev, args.out) if rev else REPO
        out_file = args.out / f"{label}.npz"
        # A git revision's poses are kept per case (resumable); the working tree's are always re-tracked.
        cache = ["--cache", str(args.out / "poses" / (tree.name + _digest(args.overrides, args.frames)))] if rev else []
        subprocess.run([sys.executable, __file__, "--track", str(tree), str(cases_file), str(out_file), *cache,
                        "--overrides", *args.overrides], check=True, cwd=tree)
        results.append(np.load(out_file))
    from gtr.io.sequence import open_sequence

    print(f"\n{args.base} → {args.new or 'working tree'}, overrides {args.overrides or 'none'}, {args.frames} frames\n")
    print("| case | max ΔR ° | max Δt mm | mean R° base → new | mean T mm base → new | frames/s base → new |")
    print("|---|---|---|---|---|---|")
    same, ratios, reused = 0, [], 0
    for case in cases:
        a, b = results[0][case["name"]], results[1][case["name"]]
        gt = open_sequence(case["data"], check_images=False).gt_poses()
        (ra, ta), (rb, tb) = _errors(a, gt), _errors(b, gt)
        dr, dt = _difference(a, b)
        same += dr <= 1e-6 and dt <= 1e-6
        fa, fb = (float(r[f"{case['name']}__fps"]) for r in results)
        cached = [f"{case['name']}__cached" in r for r in results]
        if any(cached):   # tracked by an earlier run, on another day's machine: no speed ratio
            reused += 1
        else:
            ratios.append(fb / fa)
        marks = ["*" if c else "" for c in cached]
        print(f"| {case['name']} | {dr:.1e} | {dt:.1e} | {ra:.3f} → {rb:.3f} | {ta:.3f} → {tb:.3f} | "
              f"{fa:.2f}{marks[0]} → {fb:.2f}{marks[1]} |")
    print(f"\n{same} of {len(cases)} cases agree to 1e-6° and 1e-6 mm", end="")
    if ratios:
        print(f"; frames/s new / base: median ×{np.median(ratios):.2f}, "
              f"range ×{min(ratios):.2f}–×{max(ratios):.2f} over {len(ratios)} cases (tracking + offline spin graph, image decoding included; the revisions "
              "run one after the other, so run it alone)", end="")
    print(f"; * = poses cached from an earlier run ({reused} cases, left out of the speed ratio)" if reused else "")


if __name__ == "__main__":
    main()
