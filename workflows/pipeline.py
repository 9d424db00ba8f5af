"""The main job: input -> validate -> ingest (Ray task) -> track (Ray actor) -> outputs -> mesh (Ray task)
-> evaluate.

Every stage reads from and writes to the run store / run folder, so running the same command again
resumes: ingested frames are not re-read, tracked frames are not re-tracked, a finished mesh is kept.
The 3DGS route (issues 4 and 6) and loop closure (issue 5) are not part of this pipeline yet.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import ray
from omegaconf import DictConfig, OmegaConf

from gtr.errors import GtrError, Problem
from gtr.io.sequence import open_sequence
from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.synth.trajectory import TurntableTrajectory
from gtr.metrics.evaluation import evaluate_run
from workflows.ingest import first_mask_from_prompt, ingest_sequence
from workflows.outputs import write_pose_outputs
from workflows.reconstruct import reconstruct, write_report
from workflows.runlock import install_stop_handlers, raise_if_interrupted
from workflows.runtime import actor_options, ensure_ray, remote_options, run_stage
from workflows.track import TrackingActor, tracker_config

log = logging.getLogger("gtr")
current_stage = "start-up"  # the stage running now (named when a run is interrupted)


def _stage(name: str) -> float:
    """Start stage ``name``: a stop signal swallowed in the stage before ends the run here."""
    global current_stage
    raise_if_interrupted()
    current_stage = name
    return time.perf_counter()


def synth_spec(cfg: DictConfig) -> SynthSpec:
    """The SynthSpec of the ``synth`` config group."""
    s = cfg.synth
    trajectory = TurntableTrajectory(turn_deg=float(s.get("turn_deg", 360.0)), tilt_deg=float(s.get("tilt_deg", 110.0)))
    return SynthSpec(object=str(s.object), frames=int(s.frames), seed=int(s.seed), noise=str(s.noise),
                     width=int(s.width), height=int(s.height), ycb_dir=cfg.ycb_dir, trajectory=trajectory,
                     variety=str(s.get("variety", "classic")), occluder=str(s.get("occluder", "none")))


def resolve_input(cfg: DictConfig, out_dir: Path) -> Path:
    """The sequence folder to run on; for input=demo, generate it under ``out_dir/input`` once."""
    if cfg.input is None or not str(cfg.input).strip():
        raise GtrError([Problem(Path("input"), "is empty: give a sequence folder, e.g. input=path/to/seq")])
    if str(cfg.input) != "demo":
        return Path(str(cfg.input))
    seq_dir = out_dir / "input"
    if (seq_dir / "synth.json").is_file():
        log.info("demo input already generated at %s", seq_dir)
        return seq_dir
    spec = synth_spec(cfg)
    log.info("generating demo sequence: %s, %d frames, noise=%s", spec.object, spec.frames, spec.noise)
    return generate_sequence(spec, seq_dir, progress=bool(cfg.progress))


def run_pipeline(cfg: DictConfig, out_dir: Path) -> dict:
    """Run every implemented stage into ``out_dir``; returns the timings written to timings.json."""
    out_dir.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    start = _stage("input")

    seq_dir = resolve_input(cfg, out_dir)
    timings["input_s"] = time.perf_counter() - start

    mark = _stage("validation")
    depth_scale = float(cfg.get("depth_scale", 0.001))
    prompt = cfg.get("first_mask")
    seq = open_sequence(seq_dir, check_images=bool(cfg.validate_images), depth_scale_m=depth_scale,
                        first_mask_required=not prompt)
    for warning in seq.warnings:
        log.warning("%s", warning)
    first_mask = str(first_mask_from_prompt(seq, prompt, out_dir)) if prompt else None
    timings["validate_s"] = time.perf_counter() - mark
    log.info("sequence %s: %d frames %dx%d, GT poses: %s", seq.root, len(seq), seq.width, seq.height,
             "yes" if seq.has_gt_poses else "no")

    inline = bool(cfg.ray.get("inline", False))  # a batch job: every stage runs in this process
    if not inline:
        mark = _stage("ray start-up")
        ensure_ray(cfg.ray)
        install_stop_handlers()  # ray.init installs its own SIGTERM handler
        timings["ray_init_s"] = time.perf_counter() - mark

    mark = _stage("ingest")
    store_path = out_dir / "run.zarr"
    result = run_stage(cfg.ray, remote_options(cfg.ray), ingest_sequence, str(seq.root), str(store_path),
                       bool(cfg.progress), depth_scale, first_mask)
    timings["ingest_s"] = time.perf_counter() - mark
    log.info("ingest: %d frames written; store: %s", result["written"], result["status"])

    mark = _stage("tracking")
    config = tracker_config(_plain(cfg.tracker), _plain(cfg.refine), _plain(cfg.pgo), _plain(cfg.spin))
    if inline:
        tracked = TrackingActor(str(store_path), vars(config)).run(bool(cfg.progress))
    else:
        actor = ray.remote(**actor_options(cfg.ray))(TrackingActor).remote(str(store_path), vars(config))
        tracked = ray.get(actor.run.remote(bool(cfg.progress)))
        ray.kill(actor)
    timings["track_s"] = time.perf_counter() - mark
    if tracked["offline_pgo"] is not None:
        offline = tracked["offline_pgo"]
        timings["pgo_offline_s"] = offline["seconds"]
        timings["track_s"] -= timings["pgo_offline_s"]
        log.info("offline loop closure: %d loop(s) closed, %d keyframes moved (%.1f s)", offline["closures"],
                 offline["keyframes_moved"], offline["seconds"])
    if tracked["spin_graph"] is not None:
        spin = tracked["spin_graph"]
        timings["spin_graph_s"] = spin["seconds"]
        timings["track_s"] -= timings["spin_graph_s"]
        if spin["declined"]:
            log.info("spin graph: spin not corrected (%s); %d keyframes turned onto their own surface's axis "
                     "(%.1f s)", spin["declined"], spin.get("axes_aligned", 0), spin["seconds"])
        else:
            log.info("spin graph: %d keyframes corrected (largest %.1f°; %d keyframes with a %s strip, %d pairs "
                     "spanning %.0f%% of the turn; %.1f s)", spin["keyframes_moved"], spin["max_correction_deg"],
                     spin["measured"], spin.get("strips", "print"), spin["pairs"],
                     100 * spin["coverage"], spin["seconds"])
    if tracked["resumed_at"] is not None:
        log.info("tracking resumed at frame %d", tracked["resumed_at"])
    summary = write_pose_outputs(str(store_path), str(out_dir))
    if tracked["tracked"]:
        timings["track_fps"] = tracked["tracked"] / timings["track_s"]
    log.info("tracked %d frames (%.1f s), %d keyframes, flags %s", tracked["tracked"], timings["track_s"],
             summary["keyframes"], summary["flags"] or "none")
    if summary["flags"].get("absent"):
        log.warning("%d frames without the object in view: their poses are held (flag absent in frames.csv)",
                    summary["flags"]["absent"])

    mark = _stage("reconstruction")
    recon_seconds = reconstruct(store_path, out_dir, _plain(cfg.recon), cfg.ray, bool(cfg.progress))
    timings.update(recon_seconds)
    timings["recon_s"] = time.perf_counter() - mark

    if seq.has_gt_poses:
        mark = _stage("evaluation")
        try:
            metrics = evaluate_run(out_dir, seq.root)
        except Exception as error:  # noqa: BLE001 - a late stage never throws away what earlier ones wrote
            log.warning("evaluation failed (%s: %s); report and timings are still written", type(error).__name__,
                        str(error).splitlines()[0] if str(error) else "no detail")
        else:
            shape = f", CD {metrics['CD_mm']:.2f} mm, F {metrics['F_score']:.3f}" if "CD_mm" in metrics else ""
            log.info("metrics: R_err %.2f deg, T_err %.2f mm, ADD-S AUC %.1f%s", metrics["R_err_deg"],
                     metrics["T_err_mm"], metrics["ADDS_auc"], shape)
        timings["eval_s"] = time.perf_counter() - mark
    mark = _stage("report")
    gt = seq.gt_poses() if seq.has_gt_poses else None
    run_stage(cfg.ray, remote_options(cfg.ray), write_report, str(store_path), str(out_dir), gt)
    timings["report_s"] = time.perf_counter() - mark
    log.info("report: %s, %s", out_dir / "report.png", out_dir / "trajectory.png")
    timings["total_s"] = time.perf_counter() - start
    report = {"stages_s": {k: round(v, 3) for k, v in timings.items()}, "tracker_median_ms": summary["median_ms"],
              "keyframes": summary["keyframes"], "flags": summary["flags"]}
    worked = result["written"] or tracked["tracked"] or tracked["offline_pgo"] is not None \
        or tracked["spin_graph"] is not None or recon_seconds
    if worked or not (out_dir / "timings.json").is_file():
        (out_dir / "timings.json").write_text(json.dumps(report, indent=2))
    else:  # a rerun with nothing to redo keeps the timings of the run that did the work
        log.info("nothing to redo: %s kept", out_dir / "timings.json")
    return timings


def _plain(node) -> dict:
    return dict(OmegaConf.to_container(node, resolve=True))
