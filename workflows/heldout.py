"""``gtr bench --split dev|heldout``: randomised objects, development and held-out seeds, two baselines.

    gtr bench --split heldout --out runs/heldout [--objects box,can,...] [--noise none,real]
              [--occluder none,hand] [--width 320 --height 240] [--sweep refine=icp,auto]

Every sequence is drawn with ``variety=random`` (shape, print family, material, light, table and cast
shadows from the seed). Development seeds (``DEV_SEEDS``) are free to look at and tune on; held-out
seeds (``HELDOUT_SEEDS``) are for reporting only. Each sequence is tracked in-process with gtr's
composed Hydra config (the default route unless ``--sweep`` overrides it; the same ``OnlineTracker``
the tracking actor drives), its keyframes fused into a TSDF mesh, and compared with open3d's
frame-to-frame RGB-D odometry and point-to-plane ICP on the same frames (each with a TSDF of every
4th frame for its Chamfer distance). Per class the table gives the median, 90th percentile and worst
per-sequence mean rotation error, the median translation error and CD, and counts the sequences where
gtr is more than 1° above the better baseline; ``heldout.png`` plots the per-sequence errors.
Results per sequence are cached under OUT/cases, so a re-run resumes.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import itertools
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from gtr.geometry import invert_pose
from gtr.io.sequence import Sequence, open_sequence
from gtr.metrics.pose import evaluate_poses
from gtr.metrics.evaluation import load_gt_mesh, model_points
from gtr.metrics.shape import evaluate_shape
from gtr.recon.tsdf import TsdfConfig, fuse_tsdf
from gtr.pgo.spin import optimise_spin_over, spin_unmeasured, spin_view
from gtr.results import FLAG_LOST, FLAG_RELOCALISED
from gtr.synth.generate import RENDERER_VERSION, SynthSpec, generate_sequence
from gtr.synth.trajectory import TurntableTrajectory
from gtr.tracking.odometry import IcpBaseline, OdometryBaseline
from gtr.tracking.tracker import OnlineTracker, TrackerConfig

DEV_SEEDS = tuple(range(1000, 1012))        # tune on these
HELDOUT_SEEDS = tuple(range(2000, 2012))    # report on these, never tune
SPLITS = {"dev": DEV_SEEDS, "heldout": HELDOUT_SEEDS}
GTR = "gtr"
ODOMETRY = "open3d RGB-D odometry"
ICP = "open3d point-to-plane ICP"
BASELINES = (ODOMETRY, ICP)
BASELINE_TSDF_STRIDE = 4
FIRST_MASK = "[first mask]"  # method label suffix of the first-mask-only runs
PERTURBED = "[mask -1 px #{}]"  # method label suffix of the runs with frame 0's mask one pixel short (--perturb)
PERTURBED_MARK = PERTURBED.split("#")[0]  # "[mask -1 px ": what every such label holds


@dataclass(frozen=True)
class Case:
    name: str
    noise: str
    occluder: str
    seed: int

    @property
    def folder_name(self) -> str:
        return f"{self.name.replace(':', '-')}_{self.noise}_{self.occluder}_s{self.seed}"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--split", default=None, help="dev, heldout or dev,heldout: the randomised protocol")
    p.add_argument("--occluder", default="none", help="none, hand or none,hand (randomised protocol)")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--max-seeds", type=int, default=None, help="use only the first N seeds of each split")
    p.add_argument("--turn-deg", type=float, default=360.0, help="turntable yaw (short runs turn less)")
    p.add_argument("--tilt-deg", type=float, default=110.0, help="the final tilt")
    p.add_argument("--masks", default="per_frame",
                   help="per_frame, first or per_frame,first: gtr given every frame's mask, or frame 0's only "
                        "(the rest propagated by the tracker; the baselines always get every mask)")
    p.add_argument("--variant", action="append", default=[],
                   help="one more gtr config to run beside the defaults: space-separated overrides (repeatable)")
    p.add_argument("--perturb", type=int, default=0,
                   help="each gtr method N more times with frame 0's mask short of one pixel (its k-th, row-major, "
                        "k = 1..N): a low-texture symmetric object's spin can move by degrees on that alone, so "
                        "per-sequence differences below that spread are chance (README Results, session 16)")
    p.add_argument("--jobs", type=int, default=1,
                   help="sequences run at once as Ray tasks of 1 CPU each on a private local Ray (1 = in this "
                        "process, one after another)")
    p.add_argument("--address", default=None,
                   help="run the sequences as Ray tasks on this running cluster (HOST:PORT, auto); every node "
                        "must see --out at the same path")


def composed_config(overrides: list[str]) -> TrackerConfig:
    """The tracker config that ``gtr input=... <overrides>`` would run with."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    from workflows.track import tracker_config

    GlobalHydra.instance().clear()
    with initialize_config_module(config_module="conf", version_base=None):
        cfg = compose(config_name="config", overrides=["input=none", *overrides])
    plain = {k: dict(OmegaConf.to_container(cfg[k], resolve=True)) for k in ("tracker", "refine", "pgo", "spin")}
    return tracker_config(plain["tracker"], plain["refine"], plain["pgo"], plain["spin"])


def sweep_configs(sweeps: list[str]) -> list[tuple[str, list[str]]]:
    """(label, overrides) for the cartesian product of ``key=a,b`` sweeps; the defaults when none."""
    if not sweeps:
        return [("defaults", [])]
    axes = []
    for sweep in sweeps:
        key, values = sweep.split("=", 1)
        axes.append([f"{key}={v}" for v in values.split(",")])
    return [(" ".join(combo), list(combo)) for combo in itertools.product(*axes)]


def track_sequence(seq: Sequence, config: TrackerConfig, first_mask_only: bool = False,
                   first_mask: np.ndarray | None = None) -> dict:
    """Run the online tracker over ``seq``; poses [N, 4, 4], flags, keyframes, masks used, frames/s.
    ``first_mask_only``: the tracker gets frame 0's mask only and propagates the others; ``first_mask``:
    frame 0's mask instead of the sequence's (e.g. one made from a prompt)."""
    tracker = OnlineTracker(seq.K, config)
    poses, flags, keyframes, masks, confidence = [], [], [], [], []
    start = time.perf_counter()
    for i in range(len(seq)):
        given = seq.mask(i) if i == 0 or not first_mask_only else None
        if i == 0 and first_mask is not None:
            given = first_mask
        result = tracker.step(seq.rgb(i), seq.depth_m(i), given, index=i)
        poses.append(result.ob_in_cam)
        flags.append(result.flags)
        masks.append(result.mask)
        confidence.append(result.confidence)
        if result.keyframe:
            keyframes.append(i)
        if result.corrected_keyframes:  # a loop closed: re-express earlier frames on their keyframes
            poses = _reexpress(poses, keyframes, result.corrected_keyframes)
    corrected = tracker.finish()
    if corrected:
        poses = _reexpress(poses, keyframes, corrected)
    found = optimise_spin_over(  # the offline spin graph, as the tracking actor runs it after the last frame
        keyframes, [spin_unmeasured(flags[i], config.spin) for i in keyframes],
        lambda i, low: spin_view(i, seq.rgb(i), seq.depth_m(i), masks[i], poses[i], low), seq.K, config.spin)
    if found.poses:
        poses = _reexpress(poses, keyframes, found.poses)
    seconds = time.perf_counter() - start
    return {"poses": np.stack(poses), "flags": np.asarray(flags), "keyframes": keyframes, "masks": masks,
            "confidence": np.asarray(confidence), "fps": len(seq) / seconds}


def _reexpress(poses: list[np.ndarray], keyframes: list[int], corrected: dict[int, np.ndarray]) -> list[np.ndarray]:
    from gtr.pgo.loop import reexpress_poses

    stacked = np.stack(poses)
    return list(reexpress_poses(stacked, np.isin(np.arange(len(stacked)), keyframes), corrected))


def _mesh_metrics(seq: Sequence, frames: list[int], poses: np.ndarray, masks, gt_mesh) -> dict:
    items = [(seq.rgb(i), seq.depth_m(i), masks[i] if masks is not None else seq.mask(i), poses[i]) for i in frames]
    mesh = fuse_tsdf(items, seq.K, TsdfConfig())
    if len(mesh.faces) == 0 or gt_mesh is None:
        return {"CD_mm": None, "F_score": None}
    gt = seq.gt_poses()
    mesh.apply_transform(invert_pose(gt[0]) @ poses[0])
    return evaluate_shape(mesh, gt_mesh).summary()


def evaluate_case(seq: Sequence, poses: np.ndarray, frames: list[int], masks=None) -> dict:
    gt_mesh = load_gt_mesh(seq.gt_mesh_path)
    metrics = evaluate_poses(poses, seq.gt_poses(), model_points(seq, gt_mesh))
    row = {k: v for k, v in metrics.summary().items() if k in ("R_err_deg", "T_err_mm", "ADD_auc", "ADDS_auc")}
    row["R_per_frame"] = [round(float(e), 4) for e in metrics.per_frame["R_err_deg"]]
    row.update({k: v for k, v in _mesh_metrics(seq, frames, poses, masks, gt_mesh).items()
                if k in ("CD_mm", "F_score")})
    return row


def settings_digest(config: TrackerConfig) -> str:
    """A short digest of every tracker setting (offline passes included): a cached gtr row is reused only
    under the same settings, so a change of the defaults re-runs it."""
    text = json.dumps(dataclasses.asdict(config), sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def _stale(data: Path) -> bool:
    """A cached sequence folder rendered by another renderer version than this generator's."""
    info_path = data / "synth.json"
    if not info_path.is_file():
        return False
    info = json.loads(info_path.read_text())
    return info.get("renderer", {}).get("version", 1) != RENDERER_VERSION


def run_case(case: Case, args, configs: list[tuple[str, list[str]]], baselines: bool,
             mask_modes: tuple[str, ...] = ("per_frame",)) -> list[dict]:
    """Generate (once) and evaluate one sequence: gtr per config (and mask mode) and the two baselines
    (cached). A first-mask-only run also gets the IoU of each propagated mask with the true one."""
    data = args.out / "data" / case.folder_name
    if _stale(data):  # rendered by an older renderer: regenerated, and its cached rows dropped
        shutil.rmtree(data, ignore_errors=True)
        for cached in (args.out / "cases").glob(f"{case.folder_name}__*.json"):
            cached.unlink()
    if not (data / "synth.json").is_file():
        generate_sequence(SynthSpec(object=case.name, frames=args.frames, noise=case.noise, seed=case.seed,
                                    width=args.width, height=args.height, variety="random",
                                    occluder=case.occluder, ycb_dir=args.ycb_dir,
                                    trajectory=TurntableTrajectory(turn_deg=args.turn_deg, tilt_deg=args.tilt_deg)),
                          data, progress=False)
    seq = None
    info = json.loads((data / "synth.json").read_text())
    rows = []
    methods = [(f"{GTR} {label}" if label != "defaults" else GTR, overrides, False) for label, overrides in configs]
    if "first" in mask_modes:
        first = [(f"{name} {FIRST_MASK}", overrides, True) for name, overrides, _ in methods]
        methods = (methods if "per_frame" in mask_modes else []) + first
    methods = [(*m, 0) for m in methods] + [(f"{name} {PERTURBED.format(k)}", overrides, first_only, k)
                                            for name, overrides, first_only in methods
                                            for k in range(1, getattr(args, "perturb", 0) + 1)]
    if baselines:
        methods += [(b, None, False, 0) for b in BASELINES]
    for method, overrides, first_mask_only, perturbed in methods:
        cache = args.out / "cases" / f"{case.folder_name}__{method.replace(' ', '_').replace('=', '-')}.json"
        config = composed_config(overrides) if overrides is not None else None
        settings = settings_digest(config) if config is not None else None
        if cache.is_file():
            cached = json.loads(cache.read_text())
            if cached.get("settings") == settings:  # a gtr row of other defaults (a changed release) is re-run
                rows.append(cached)
                continue
        seq = seq or open_sequence(data, check_images=False)
        start = time.perf_counter()
        if overrides is None:
            baseline = (OdometryBaseline(seq.K, seq.width, seq.height) if method == ODOMETRY else IcpBaseline(seq.K))
            poses = np.stack([baseline.step(seq.rgb(i), seq.depth_m(i), seq.mask(i)) for i in range(len(seq))])
            fps = len(seq) / (time.perf_counter() - start)
            row = evaluate_case(seq, poses, list(range(0, len(seq), BASELINE_TSDF_STRIDE)))
            extra = {}
        else:
            tracked = track_sequence(seq, config, first_mask_only,
                                     one_pixel_short(seq.mask(0), perturbed) if perturbed else None)
            fps = tracked["fps"]
            row = evaluate_case(seq, tracked["poses"], tracked["keyframes"], tracked["masks"])
            flags = tracked["flags"]
            extra = {"mask_IoU": mask_ious(seq, tracked["masks"])} if first_mask_only else {}
            extra |= {"lost": int(np.count_nonzero(flags & FLAG_LOST)),
                     "relocalised": int(np.count_nonzero(flags & FLAG_RELOCALISED)),
                     "keyframes": len(tracked["keyframes"]),
                     "confidence_median": float(np.median(tracked["confidence"]))}
        row.update({"method": method, "settings": settings, "sequence": case.folder_name, "object": case.name,
                    "noise": case.noise, "occluder": case.occluder, "seed": case.seed, "print": info["object"]["print"],
                    "fps": fps, **extra})
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_text(json.dumps(row, default=float))
        rows.append(row)
    return rows


def perturbation_table(rows_by_split: dict[str, list[dict]], objects: list[str]) -> str:
    """Markdown per (split, class, gtr method): median and worst over the sequences of the spread (max −
    min, degrees) of the rotation error over the method's run and its one-pixel-short runs."""
    lines = ["| split | class | method | n | R° spread median | R° spread worst |", "|---|---|---|---|---|---|"]
    for split, rows in rows_by_split.items():
        bases = [m for m in dict.fromkeys(r["method"] for r in rows) if m not in BASELINES and PERTURBED_MARK not in m]
        for name in objects:
            for base in bases:
                spreads = []
                for sequence in dict.fromkeys(r["sequence"] for r in rows if r["object"] == name):
                    errors = [r["R_err_deg"] for r in rows if r["sequence"] == sequence
                              and (r["method"] == base or r["method"].startswith(f"{base} {PERTURBED_MARK}"))]
                    if len(errors) > 1:
                        spreads.append(max(errors) - min(errors))
                if spreads:
                    lines.append(f"| {split} | {name} | {base} | {len(spreads)} | {np.median(spreads):.2f} | "
                                 f"{max(spreads):.2f} |")
    return "\n".join(lines)


def one_pixel_short(mask: np.ndarray, k: int) -> np.ndarray:
    """``mask`` without its ``k``-th pixel (1-based, row-major order): the smallest change to frame 0's mask
    (the object frame's origin moves by far less than a millimetre)."""
    out = mask.copy()
    ys, xs = np.nonzero(out)
    out[ys[k - 1], xs[k - 1]] = False
    return out


def mask_ious(seq: Sequence, masks: list[np.ndarray]) -> list[float]:
    """IoU of the tracker's mask of each frame after the first with the true visible-object mask
    (``masks_true/`` where the generator jittered ``masks/`` like a segmenter, else ``masks/``); NaN where
    both are empty."""
    ious = []
    for i in range(1, len(seq)):
        truth, used = true_mask(seq, i), masks[i]
        union = np.count_nonzero(truth | used) if truth is not None and used is not None else 0
        ious.append(round(np.count_nonzero(truth & used) / union, 4) if union else float("nan"))
    return ious


def true_mask(seq: Sequence, index: int) -> np.ndarray | None:
    """Frame ``index``'s exact visible-object mask: ``masks_true/<id>.png`` when the generator wrote one
    (``noise=real`` jitters ``masks/``), else the sequence's own mask."""
    path = seq.root / "masks_true" / f"{seq.frame_ids[index]}.png"
    if path.is_file():
        return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) > 0
    return seq.mask(index)


def _stats(values: list[float]) -> tuple[float, float, float]:
    a = np.asarray(values, np.float64)
    return float(np.median(a)), float(np.percentile(a, 90)), float(a.max())


def _fmt(value: float | None) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.2f}"


def split_table(rows: list[dict], split: str, objects: list[str], noises: list[str], occluders: list[str]) -> str:
    """Markdown per (noise, occluder, class): per-method median / p90 / worst R, median T and CD; the count
    of sequences where a gtr method is > 1° above the better baseline."""
    lines = ["| split | noise | occluder | class | method | n | R° median | R° p90 | R° worst | T mm median | "
             "CD mm median | F median | mask IoU median | > best baseline + 1° |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for noise, occluder, name in itertools.product(noises, occluders, objects):
        chosen = [r for r in rows if r["noise"] == noise and r["occluder"] == occluder and r["object"] == name]
        best = {}
        for r in chosen:
            if r["method"] in BASELINES:
                best[r["sequence"]] = min(best.get(r["sequence"], np.inf), r["R_err_deg"])
        for method in methods:
            mine = [r for r in chosen if r["method"] == method]
            if not mine:
                continue
            median, p90, worst = _stats([r["R_err_deg"] for r in mine])
            t_median = float(np.median([r["T_err_mm"] for r in mine]))
            cds = [r["CD_mm"] for r in mine if r.get("CD_mm") is not None]
            cd = float(np.median(cds)) if cds else None
            fs = [r["F_score"] for r in mine if r.get("F_score") is not None]
            f_median = float(np.median(fs)) if fs else None
            ious = [np.nanmedian(r["mask_IoU"]) for r in mine if r.get("mask_IoU")]
            iou = float(np.median(ious)) if ious else None
            compared = [r for r in mine if r["sequence"] in best]
            if method in BASELINES:
                over = ""
            elif not compared:  # no baseline ran on these sequences (--no-baseline): nothing to count
                over = "–"
            else:
                worse = [r["sequence"] for r in compared if r["R_err_deg"] > best[r["sequence"]] + 1.0]
                over = f"{len(worse)} of {len(compared)}"
            lines.append(f"| {split} | {noise} | {occluder} | {name} | {method} | {len(mine)} | {median:.2f} | "
                         f"{p90:.2f} | {worst:.2f} | {t_median:.2f} | {_fmt(cd)} | {_fmt(f_median)} | {_fmt(iou)} | {over} |")
    return "\n".join(lines)


def gap_table(rows_by_split: dict[str, list[dict]], objects: list[str], noises: list[str], occluders: list[str]) -> str:
    """Median rotation error of each gtr method, development seeds beside held-out seeds."""
    splits = list(rows_by_split)
    methods = [m for m in dict.fromkeys(r["method"] for rows in rows_by_split.values() for r in rows) if m not in BASELINES]
    lines = ["| noise | occluder | class | method | " + " | ".join(f"{s} R° median (n)" for s in splits) + " |",
             "|---|---|---|---|" + "---|" * len(splits)]
    for noise, occluder, name, method in itertools.product(noises, occluders, objects, methods):
        cells = []
        for split in splits:
            mine = [r["R_err_deg"] for r in rows_by_split[split] if r["noise"] == noise and r["occluder"] == occluder
                    and r["object"] == name and r["method"] == method]
            cells.append(f"{np.median(mine):.2f} ({len(mine)})" if mine else "–")
        lines.append(f"| {noise} | {occluder} | {name} | {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(rows: list[dict], objects: list[str], path: Path, title: str) -> None:
    """Per-sequence mean rotation error per class and method (log scale), one dot per sequence."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    colours = [(200, 60, 20), (40, 140, 40), (30, 30, 200), (150, 0, 150), (0, 150, 150)]
    groups = [(n, o) for n in dict.fromkeys(r["noise"] for r in rows) for o in dict.fromkeys(r["occluder"] for r in rows)]
    col_w, height, left, top = 60 * len(methods), 360, 70, 50
    width = max(left + col_w * len(objects) * len(groups) + 20, 760)  # room for the title and legend
    image = np.full((top + height + 90, width, 3), 255, np.uint8)
    lo, hi = -2.0, np.log10(180.0)

    def y_of(value: float) -> int:
        return int(top + height - (np.clip(np.log10(max(value, 1e-2)), lo, hi) - lo) / (hi - lo) * height)

    for tick in (0.01, 0.1, 1, 10, 100):
        y = y_of(tick)
        cv2.line(image, (left, y), (width - 20, y), (220, 220, 220), 1)
        cv2.putText(image, f"{tick:g}", (8, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(image, title + "  (mean rotation error per sequence, deg, log)", (left, 20),
                cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    x0 = left
    for noise, occluder in groups:
        for name in objects:
            for k, method in enumerate(methods):
                values = [r["R_err_deg"] for r in rows if r["object"] == name and r["method"] == method
                          and r["noise"] == noise and r["occluder"] == occluder]
                cx = x0 + 30 + 60 * k
                for j, value in enumerate(sorted(values)):
                    cv2.circle(image, (cx - 12 + (j % 5) * 6, y_of(value)), 3, colours[k % len(colours)], -1, cv2.LINE_AA)
                if values:
                    y = y_of(float(np.median(values)))
                    cv2.line(image, (cx - 16, y), (cx + 16, y), (0, 0, 0), 2)
            cv2.putText(image, name, (x0 + 8, top + height + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
            cv2.putText(image, f"{noise}/{occluder}", (x0 + 8, top + height + 34), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                        (80, 80, 80), 1, cv2.LINE_AA)
            x0 += col_w
            cv2.line(image, (x0, top), (x0, top + height), (180, 180, 180), 1)
    for k, method in enumerate(methods):
        cv2.circle(image, (left + 10 + 260 * k, top + height + 60), 5, colours[k % len(colours)], -1)
        cv2.putText(image, method, (left + 20 + 260 * k, top + height + 65), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), image)


def _run_case_capped(case: Case, args, configs, baselines: bool, mask_modes: tuple[str, ...]) -> list[dict]:
    """:func:`run_case` in a Ray task of 1 CPU: numeric threads capped to it first."""
    from workflows.batch import cap_threads

    cap_threads(1)
    return run_case(case, args, configs, baselines, mask_modes)


def run_cases(cases: list[Case], args, configs, mask_modes: tuple[str, ...]):
    """(case, rows) per case in order: in this process (``--jobs 1``, no ``--address``), or as Ray tasks of
    1 CPU each (a private local Ray with ``--jobs`` CPUs, or the cluster at ``--address``). Each case's
    rows are cached in OUT/cases, so a task that Ray retries, or a rerun, redoes only what is missing."""
    baselines = not args.no_baseline
    if args.jobs <= 1 and not args.address:
        for case in cases:
            yield case, run_case(case, args, configs, baselines, mask_modes)
        return
    import ray
    from omegaconf import OmegaConf

    from workflows.runtime import ensure_ray

    ensure_ray(OmegaConf.create({"address": args.address, "num_cpus": None if args.address else args.jobs,
                                 "include_dashboard": False, "connect_timeout_s": 10.0}))
    args.out = args.out.resolve()
    task = ray.remote(num_cpus=1, max_retries=2)(_run_case_capped)
    refs = [task.remote(case, args, configs, baselines, mask_modes) for case in cases]
    for case, ref in zip(cases, refs):
        yield case, ray.get(ref)


def main(args) -> int:
    """Run the randomised protocol for ``args.split``; prints and writes OUT/heldout.md, .json, .png."""
    splits = args.split.split(",")
    for split in splits:
        if split not in SPLITS:
            raise SystemExit(f"gtr bench: error: --split must be dev, heldout or both. Got {split!r}")
    objects, noises, occluders = args.objects.split(","), args.noise.split(","), args.occluder.split(",")
    configs = sweep_configs(args.sweep) + [(v, v.split()) for v in args.variant]
    mask_modes = tuple(args.masks.split(","))
    if not set(mask_modes) <= {"per_frame", "first"}:
        raise SystemExit(f"gtr bench: error: --masks must be per_frame, first or both. Got {args.masks!r}")
    rows_by_split: dict[str, list[dict]] = {}
    for split in splits:
        seeds = SPLITS[split][: args.max_seeds] if args.max_seeds else SPLITS[split]
        cases = [Case(n, z, o, s) for z in noises for o in occluders for n in objects for s in seeds]
        rows = []
        for case, case_rows in run_cases(cases, args, configs, mask_modes):
            rows += case_rows
            print(f"{split} {case.folder_name}: " + ", ".join(f"{r['method']} {r['R_err_deg']:.2f}°"
                                                             for r in case_rows), flush=True)
        rows_by_split[split] = rows
    parts = []
    for split, rows in rows_by_split.items():
        seeds = sorted({r["seed"] for r in rows})
        parts.append(f"Split {split}, seeds {seeds[0]}–{seeds[-1]} ({len(seeds)} per class), {args.frames} frames "
                     f"{args.width}x{args.height}\n\n" + split_table(rows, split, objects, noises, occluders))
        plot(rows, objects, args.out / f"{split}.png", f"{split} seeds")
    if len(rows_by_split) > 1:
        parts.append("Development vs held-out, median rotation error\n\n"
                     + gap_table(rows_by_split, objects, noises, occluders))
    if getattr(args, "perturb", 0):
        parts.append("One pixel less in frame 0's mask: per class, the spread (max − min) of each sequence's "
                     "rotation error over the unperturbed run and its perturbations\n\n"
                     + perturbation_table(rows_by_split, objects))
    gtr_rows = [r for rows in rows_by_split.values() for r in rows if r["method"] not in BASELINES]
    if gtr_rows:
        parts.append("Tracking speed (frames/s, median over the sequences): " + ", ".join(
            f"{m} {np.median([r['fps'] for r in gtr_rows if r['method'] == m]):.1f}"
            for m in dict.fromkeys(r["method"] for r in gtr_rows)))
    report = "\n\n".join(parts)
    print(report)
    (args.out / "heldout.md").write_text(report + "\n")
    (args.out / "heldout.json").write_text(json.dumps(rows_by_split, default=float))
    return 0
