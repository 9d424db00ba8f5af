"""The Hydra application behind ``gtr input=SEQ output=OUT`` (and ``gtr -m ...`` sweeps)."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
import yaml
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

import conf  # noqa: F401  (registers the config groups' schemas with Hydra's ConfigStore)
from gtr.errors import GtrError, storage_failure
from workflows import pipeline
from workflows.pipeline import run_pipeline
from workflows.runlock import RunLock, install_stop_handlers, interruption, raise_if_interrupted


def report_error(error: GtrError) -> None:
    """Print one ``gtr: error: <file>: <problem>`` line per problem."""
    for problem in error.problems:
        print(f"gtr: error: {problem}", file=sys.stderr)


def write_run_config(out_dir: Path, cfg: DictConfig) -> None:
    """``OUT/.hydra/{config,overrides,hydra}.yaml`` — written here, under the run lock, rather than by
    Hydra before the job starts (a second run on the same folder would overwrite the first's)."""
    folder = out_dir / ".hydra"
    folder.mkdir(parents=True, exist_ok=True)
    hydra_cfg = HydraConfig.get()
    OmegaConf.save(cfg, folder / "config.yaml")
    (folder / "overrides.yaml").write_text(yaml.safe_dump(list(hydra_cfg.overrides.task)))
    OmegaConf.save(OmegaConf.create({"hydra": OmegaConf.to_container(hydra_cfg, resolve=False)}),
                   folder / "hydra.yaml")


failed_sweep_jobs: list[str] = []  # "-m" sweeps: one line per job that failed (the others still run)


@hydra.main(config_path="../conf", config_name="config", version_base=None)
def hydra_main(cfg: DictConfig) -> None:
    hydra_cfg = HydraConfig.get()
    out_dir = Path(hydra_cfg.runtime.output_dir)
    install_stop_handlers()
    try:
        with RunLock(out_dir, wait=bool(cfg.get("wait", False))):
            write_run_config(out_dir, cfg)
            run_pipeline(cfg, out_dir)
            raise_if_interrupted()  # a signal in the last stage is not a finished run
    except GtrError as error:
        report_error(error)
        _end_job(hydra_cfg, "; ".join(str(p) for p in error.problems))
    except BaseException as error:  # noqa: BLE001 - a stop signal may surface as another exception
        stop = interruption(error)
        failure = storage_failure(error, out_dir) if stop is None else None
        if failure is not None:  # the disk filled up or the folder turned read-only: what is stored stays
            logging.raiseExceptions = False  # app.log cannot be written either: no traceback per record
            _shutdown_ray()
            line = (f"{failure.filename or out_dir}: {failure.strerror or failure} during {pipeline.current_stage}; "
                    "everything stored before it is kept: free space or make the folder writable, then run the "
                    "same command to resume")
            print(f"gtr: error: {line}", file=sys.stderr)
            _end_job(hydra_cfg, line)
            return
        if stop is None or isinstance(error, SystemExit):
            raise
        print(f"gtr: interrupted ({stop}) during {pipeline.current_stage}; run the same command to resume",
              file=sys.stderr)
        _shutdown_ray()
        sys.exit(stop.exit_code)


def _end_job(hydra_cfg, problem: str) -> None:
    """A job that failed with a reported problem: a sweep notes it and goes on, a single run exits 2."""
    if hydra_cfg.mode == RunMode.MULTIRUN:  # one bad input does not end the sweep
        failed_sweep_jobs.append(f"job {hydra_cfg.job.num} ({' '.join(hydra_cfg.overrides.task)}): {problem}")
        return
    sys.exit(2)


def _shutdown_ray() -> None:
    try:
        import ray

        if ray.is_initialized():
            ray.shutdown()
    except Exception:  # noqa: BLE001 - shutting down after an interrupt: nothing more to do
        pass
