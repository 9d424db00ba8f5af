"""Console script ``gtr``: Hydra runs by default, plus a few plain subcommands.

    gtr input=SEQ output=OUT [overrides...]     track and reconstruct (Hydra; -m for sweeps)
    gtr demo [overrides...]                     same, on a generated synthetic sequence (input=demo)
    gtr synth --object can --frames 120 --noise real --out DIR
    gtr eval RUN_DIR SEQ_DIR                    metrics.json of a run against a sequence's GT
    gtr convert kinect SRC DST                  slambook-style Kinect folder -> sequence layout
    gtr convert rosbag BAG DST --rgb T --depth T --info T   ROS 1 / ROS 2 bag -> sequence layout
    gtr convert realsense BAG DST               RealSense .bag (rs-record) -> sequence layout, depth aligned
    gtr status RUN_DIR [--settings]             what the run store holds (for resuming), stage fingerprints
    gtr bench --out bench                       the benchmark table (multirun + odometry baseline)
    gtr batch --out SWEEP input=A,B tracker=auto,points   every (input x config) as its own Ray job
    gtr --version                               gtr's version
    gtr input=SEQ --help                        every config group and key (Hydra's help)
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from gtr.errors import GtrError, Problem

SUBCOMMANDS = ("synth", "eval", "convert", "status")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gtr", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    synth = sub.add_parser("synth", help="generate a synthetic benchmark sequence")
    synth.add_argument("--object", default="box", help="box|can|bottle|spray|drill|dino|ycb:NAME")
    synth.add_argument("--frames", type=int, default=120)
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("--noise", choices=("none", "real"), default="none")
    synth.add_argument("--width", type=int, default=640)
    synth.add_argument("--height", type=int, default=480)
    synth.add_argument("--ycb-dir", default="../shared/data/ycb")
    synth.add_argument("--variety", choices=("classic", "random"), default="classic",
                       help="random: shape, print, material, light, table and shadows drawn from --seed")
    synth.add_argument("--occluder", choices=("none", "hand"), default="none")
    synth.add_argument("--out", required=True, type=Path)
    ev = sub.add_parser("eval", help="evaluate a run folder against a sequence with ground truth")
    ev.add_argument("run_dir", type=Path, help="a run folder (output= of a run): its ob_in_cam/ poses and mesh.ply")
    ev.add_argument("sequence", type=Path, help="the sequence folder the run tracked, with annotated_poses/ "
                    "(and gt_mesh.ply for the shape metrics); writes metrics.json into the run folder")
    conv = sub.add_parser("convert", help="convert other layouts into the gtr sequence layout")
    conv.add_argument("kind", choices=("kinect", "rosbag", "realsense"),
                      help="kinect: slambook-style folder; rosbag: a ROS 1 .bag or ROS 2 bag folder; realsense: "
                           "a RealSense .bag (rs-record, RealSense Viewer), depth aligned to colour here")
    conv.add_argument("src", type=Path, help="the folder or bag to read")
    conv.add_argument("dst", type=Path, help="the sequence folder to write")
    conv.add_argument("--rgb", help="rosbag: colour topic (sensor_msgs/Image or CompressedImage)")
    conv.add_argument("--depth", help="rosbag: depth topic registered to colour (16UC1 or 32FC1 Image)")
    conv.add_argument("--info", help="rosbag: the colour camera's sensor_msgs/CameraInfo topic")
    conv.add_argument("--max-dt-ms", type=float, default=20.0,
                      help="rosbag, realsense: colour and depth pair only this close in header time (ms)")
    conv.add_argument("--depth-scale", type=float, default=0.001,
                      help="rosbag: metres per unit of 16UC1 depth (0.001 = millimetres)")
    status = sub.add_parser("status", help="show what a run store holds")
    status.add_argument("run_dir", type=Path, help="a run folder (output= of an earlier run)")
    status.add_argument("--settings", action="store_true",
                        help="print every stage's recorded settings / input fingerprint in full (JSON)")
    return parser


def _subcommand(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    if args.command == "synth":
        from gtr.synth.generate import SynthSpec, generate_sequence

        spec = SynthSpec(object=args.object, frames=args.frames, seed=args.seed, noise=args.noise,
                         width=args.width, height=args.height, ycb_dir=args.ycb_dir, variety=args.variety,
                         occluder=args.occluder)
        out = generate_sequence(spec, args.out)
        print(f"wrote {spec.frames} frames of {spec.object} (noise={spec.noise}) to {out}")
    elif args.command == "eval":
        from gtr.metrics.evaluation import evaluate_run

        metrics = evaluate_run(args.run_dir, args.sequence)
        print(json.dumps({k: v for k, v in metrics.items() if k != "per_frame"}, indent=2))
    elif args.command == "convert" and args.kind == "rosbag":
        from gtr.io.rosbag import convert_rosbag

        missing = [f"--{name}" for name in ("rgb", "depth", "info") if not getattr(args, name)]
        if missing:
            raise GtrError([Problem(args.src, f"gtr convert rosbag needs {' '.join(missing)} (topic names)")])
        done = convert_rosbag(args.src, args.dst, args.rgb, args.depth, args.info, args.max_dt_ms / 1000.0,
                              args.depth_scale)
        print(f"wrote {done.frames} frames to {done.root} ({done.skipped} colour frame(s) without depth within "
              f"{args.max_dt_ms:g} ms skipped); no masks: add masks/ or run with first_mask=[x0,y0,x1,y1]")
    elif args.command == "convert" and args.kind == "realsense":
        import numpy as np

        from gtr.io.realsense import convert_realsense

        done, streams = convert_realsense(args.src, args.dst, args.max_dt_ms / 1000.0)
        if np.any(np.abs(streams.distortion) > 1e-6):
            print(f"warning: {args.src}: the colour stream reports lens distortion "
                  f"{np.round(streams.distortion, 4).tolist()}; gtr takes it as a pinhole camera", file=sys.stderr)
        baseline_mm = np.linalg.norm(streams.depth_to_colour[:3, 3]) * 1000.0
        print(f"wrote {done.frames} frames to {done.root} ({done.skipped} colour frame(s) without depth within "
              f"{args.max_dt_ms:g} ms skipped); depth units {streams.depth_units_m:g} m, depth aligned to the "
              f"{streams.colour_size[0]}x{streams.colour_size[1]} colour camera ({baseline_mm:.1f} mm apart); "
              "no masks: add masks/ or run with first_mask=[x0,y0,x1,y1]")
    elif args.command == "convert":
        from gtr.io.kinect import convert_kinect_folder

        out = convert_kinect_folder(args.src, args.dst)
        print(f"wrote sequence to {out}")
    elif args.command == "status":
        from storage.store import RunStore

        store = RunStore.open(args.run_dir / "run.zarr" if (args.run_dir / "run.zarr").exists() else args.run_dir,
                              mode="r")
        print(f"{store.path}: {store.status().summary()}")
        print(status_details(store, full=args.settings))
    return 0


def status_details(store, full: bool = False) -> str:
    """The lines ``gtr status`` prints after the summary: each stage's fingerprint (a short hash of the
    settings or input files it last ran with — a changed one re-runs that stage and what follows) and what
    each finished whole-run stage recorded; with ``full`` the fingerprints themselves as JSON."""
    import hashlib

    lines = ["fingerprints (a change re-runs the stage and everything after it):"]
    fingerprints = store.fingerprints()
    for stage, value in fingerprints.items():
        digest = hashlib.sha1(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()[:12]
        what = "input files" if stage == "ingest" else "settings"
        lines.append(f"  {stage:8s} {digest}  {len(value)} {what}")
    if not fingerprints:
        lines.append("  none recorded")
    info = {k: v for k, v in store.stage_info().items() if v}
    if info:
        lines.append("finished stages:")
        lines += [f"  {stage:12s} " + ", ".join(f"{k}={v}" for k, v in value.items()) for stage, value in info.items()]
    if full:
        lines.append(json.dumps(fingerprints, indent=2, sort_keys=True, default=str))
    return "\n".join(lines)


def output_problem(overrides: list[str]) -> str | None:
    """Why a single run could not write its ``output=`` folder (created here when missing, as Hydra would),
    or None. Sweeps (``-m``) and interpolated paths are left to Hydra."""
    if "-m" in overrides or "--multirun" in overrides:
        return None
    values = [a.split("=", 1)[1] for a in overrides if a.startswith("output=")]
    if not values or "${" in values[-1] or not values[-1]:
        return None
    folder = Path(values[-1]).expanduser()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        return f"output={values[-1]}: cannot write the run folder there ({error.strerror or error})"
    return None


def main() -> None:
    argv = sys.argv[1:]
    if argv and argv[0] in ("--version", "-V"):
        from gtr import __version__

        print(f"gtr {__version__}")
        sys.exit(0)
    if not argv or argv[0] in ("--help", "-h", "help"):
        print(__doc__.strip())
        sys.exit(0 if argv else 2)
    if argv and argv[0] == "bench":
        from workflows.bench import main as bench_main

        sys.exit(bench_main(argv[1:]))
    if argv and argv[0] == "batch":
        from workflows.batch import main as batch_main

        sys.exit(batch_main(argv[1:]))
    if argv and argv[0] in SUBCOMMANDS:
        try:
            sys.exit(_subcommand(argv))
        except GtrError as error:
            from workflows.app import report_error

            report_error(error)
            sys.exit(2)
        except (ValueError, FileNotFoundError) as error:
            print(f"gtr: error: {error}", file=sys.stderr)
            sys.exit(2)
    if argv and argv[0] == "demo":
        sys.argv = [sys.argv[0], "input=demo", *argv[1:]]
    problem = output_problem(sys.argv[1:])
    if problem is not None:
        print(f"gtr: error: {problem}", file=sys.stderr)
        sys.exit(2)
    from workflows.app import failed_sweep_jobs, hydra_main

    hydra_main()
    if failed_sweep_jobs:  # a -m sweep ran every job; say which failed and exit non-zero
        print(f"gtr: {len(failed_sweep_jobs)} sweep job(s) failed:", file=sys.stderr)
        for line in failed_sweep_jobs:
            print(f"  {line}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
