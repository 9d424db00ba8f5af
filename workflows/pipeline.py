"""The main job: resolve the input, validate it, ingest it into the run store, evaluate what exists.

Stages so far: ``input`` (generate the demo sequence when input=demo) -> ``validate`` -> ``ingest``
(a Ray task writing run.zarr) -> ``evaluate`` (metrics.json, only once poses exist). The online
tracker and the offline reconstruction are separate issues and not part of this pipeline yet.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import ray
from omegaconf import DictConfig

from gtr.io.sequence import open_sequence
from gtr.synth.generate import SynthSpec, generate_sequence
from storage.store import RunStore
from workflows.ingest import ingest_sequence
from workflows.runtime import ensure_ray, remote_options

log = logging.getLogger("gtr")


def synth_spec(cfg: DictConfig) -> SynthSpec:
    """The SynthSpec of the ``synth`` config group."""
    s = cfg.synth
    return SynthSpec(object=str(s.object), frames=int(s.frames), seed=int(s.seed), noise=str(s.noise),
                     width=int(s.width), height=int(s.height), ycb_dir=cfg.ycb_dir)


def resolve_input(cfg: DictConfig, out_dir: Path) -> Path:
    """The sequence folder to run on; for input=demo, generate it under ``out_dir/input`` once."""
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
    start = time.perf_counter()

    seq_dir = resolve_input(cfg, out_dir)
    timings["input_s"] = time.perf_counter() - start

    mark = time.perf_counter()
    seq = open_sequence(seq_dir, check_images=bool(cfg.validate_images))
    for warning in seq.warnings:
        log.warning("%s", warning)
    timings["validate_s"] = time.perf_counter() - mark
    log.info("sequence %s: %d frames %dx%d, GT poses: %s", seq.root, len(seq), seq.width, seq.height,
             "yes" if seq.has_gt_poses else "no")

    mark = time.perf_counter()
    ensure_ray(cfg.ray)
    timings["ray_init_s"] = time.perf_counter() - mark

    mark = time.perf_counter()
    store_path = out_dir / "run.zarr"
    ingest = ray.remote(**remote_options(cfg.ray))(ingest_sequence)
    result = ray.get(ingest.remote(str(seq.root), str(store_path), bool(cfg.progress)))
    timings["ingest_s"] = time.perf_counter() - mark
    log.info("ingest: %d frames written; store: %s", result["written"], result["status"])

    store = RunStore.open(store_path, mode="r")
    status = store.status()
    if not status.complete("track"):
        log.warning("tracking is not implemented yet: run.zarr holds the frames, no poses are written "
                    "(see README, 'Status')")
    timings["total_s"] = time.perf_counter() - start
    (out_dir / "timings.json").write_text(json.dumps({k: round(v, 3) for k, v in timings.items()}, indent=2))
    return timings
