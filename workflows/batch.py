"""``gtr batch``: every (input × config) of a sweep as its own Ray job, as many at once as the cluster fits.

    gtr batch --out SWEEP input=A,B,C tracker=auto,points [key=value ...] [--cpus-per-job 1] [--memory-gb 3]
              [--retries 2] [--address HOST:PORT | auto]

An override whose value holds commas is a sweep axis (Hydra's ``-m`` syntax; a ``[...]`` list value is
one value); jobs are their product in the order given, job ``k`` runs in ``SWEEP/k`` (the run folder of
``gtr input=... output=SWEEP/k``). Each job is one Ray task with declared ``num_cpus`` and ``memory``
that runs the whole pipeline where Ray placed it (``ray.inline``), with torch, OpenMP and OpenCV threads
capped to its CPUs. A job that fails (bad input, crash) is marked failed with its one-line reason and
the others go on; a job whose node dies is retried by Ray on another node and resumes from its run
store. ``SWEEP/summary.md`` / ``summary.csv`` list every job (node, status, attempts, seconds, R/T/CD
where the input has ground truth); the exit status is 1 when any job failed. Running the same command
again skips finished jobs and resumes the others from their stores. Every node must see ``SWEEP`` and
the inputs at the same paths (a shared filesystem) and have gtr installed (README "Batch runs").
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import logging
import os
import socket
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

from gtr.errors import GtrError, Problem

JOB_RESULT = "job.json"     # written into a job's run folder when it ends (finished or failed)
BATCH_RECORD = "batch.json"  # the sweep's job list: a rerun with another list in the same folder is refused


@dataclass
class JobSpec:
    """One job of a sweep: its number, run folder and the overrides ``gtr`` composes its config from."""
    index: int
    out_dir: str
    overrides: list[str]

    @property
    def input(self) -> str:
        return next((o.split("=", 1)[1] for o in self.overrides if o.startswith("input=")), "")


@dataclass
class JobResult:
    index: int
    input: str
    overrides: list[str]
    status: str = "pending"          # done | failed | pending (interrupted before it ran)
    reason: str = ""
    node: str = ""                   # host, IP and Ray node id (short) of the attempt that ended it
    attempts: int = 0                # runs started (> 1: retried after a node or worker died)
    seconds: float = 0.0             # wall time of the attempt that ended it
    metrics: dict = field(default_factory=dict)   # R_err_deg, T_err_mm, CD_mm where GT exists


def expand_sweep(overrides: list[str]) -> list[list[str]]:
    """Hydra-style sweep: ``key=a,b`` → one list per combination, axes varied last-fastest."""
    axes = []
    for override in overrides:
        key, sep, value = override.partition("=")
        if sep and "," in value and not value.lstrip().startswith(("[", "{", "'", '"')):
            axes.append([f"{key}={v}" for v in value.split(",")])
        else:
            axes.append([override])
    return [list(combo) for combo in itertools.product(*axes)]


def absolute_inputs(override: str) -> str:
    """``input=a,b`` with every folder made absolute (a job runs in a Ray worker, not in this directory)."""
    if not override.startswith("input="):
        return override
    values = override.split("=", 1)[1].split(",")
    return "input=" + ",".join(v if v == "demo" or not v else str(Path(v).expanduser().resolve()) for v in values)


def plan_jobs(sweep_dir: Path, overrides: list[str]) -> list[JobSpec]:
    """The sweep's jobs; refuses (GtrError) a folder that already holds another sweep's job list."""
    combos = expand_sweep(overrides)
    if not any(o.startswith("input=") for o in combos[0]):
        raise GtrError([Problem(Path("input"), "gtr batch needs input=SEQ[,SEQ...] (a sequence folder, or demo)")])
    jobs = [JobSpec(k, str(sweep_dir / str(k)), combo) for k, combo in enumerate(combos)]
    record = sweep_dir / BATCH_RECORD
    listed = [job.overrides for job in jobs]
    if record.is_file():
        before = json.loads(record.read_text()).get("jobs")
        if before != listed:
            raise GtrError([Problem(record, "this sweep folder holds another sweep (other inputs or overrides); "
                                            "give another --out, or delete the folder")])
    else:
        sweep_dir.mkdir(parents=True, exist_ok=True)
        record.write_text(json.dumps({"jobs": listed}, indent=1))
    return jobs


def cap_threads(cpus: int) -> None:
    """Keep this process's numeric threads to ``cpus``: torch, OpenMP (the compiled compositing kernel,
    BLAS), OpenCV. A job given 1 CPU that spawned a thread per core would slow every job beside it."""
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[name] = str(cpus)
    import cv2
    import torch

    torch.set_num_threads(cpus)
    cv2.setNumThreads(cpus)


def _job_config(job: JobSpec):
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_module(config_module="conf", version_base=None):
        return compose(config_name="config", overrides=[*job.overrides, f"output={job.out_dir}",
                                                        "ray.inline=true", "progress=false"])


def run_job(job: JobSpec, cpus: int, batch_id: str = "") -> JobResult:
    """Run one job's whole pipeline in this process (inside its Ray task): never raises for the job's own
    failures, which come back as ``status="failed"`` with a one-line reason (the traceback, if any, in
    ``SWEEP/k/error.txt``)."""
    import yaml
    from omegaconf import OmegaConf

    from workflows.pipeline import run_pipeline
    from workflows.runlock import RunLock

    out_dir = Path(job.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    result = JobResult(job.index, job.input, job.overrides, node=_node_name())
    with open(out_dir / "attempts.log", "a") as attempts:   # one line per start: retries are visible
        attempts.write(f"{batch_id} {time.time():.0f} {result.node}\n")
    result.attempts = count_attempts(out_dir, batch_id)
    cap_threads(cpus)
    handler = logging.FileHandler(out_dir / "gtr.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logger = logging.getLogger("gtr")
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    start = time.perf_counter()
    try:
        cfg = _job_config(job)
        with RunLock(out_dir, wait=True):  # a retry waits for its dead attempt's worker to let go
            (out_dir / ".hydra").mkdir(exist_ok=True)
            OmegaConf.save(cfg, out_dir / ".hydra" / "config.yaml")
            (out_dir / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(list(job.overrides)))
            run_pipeline(cfg, out_dir)
        result.status = "done"
        metrics = out_dir / "metrics.json"
        if metrics.is_file():
            values = json.loads(metrics.read_text())
            result.metrics = {k: values[k] for k in ("R_err_deg", "T_err_mm", "CD_mm") if values.get(k) is not None}
    except GtrError as error:
        result.status, result.reason = "failed", "; ".join(str(p) for p in error.problems)
    except Exception as error:  # noqa: BLE001 - one job's crash is its own result, not the sweep's end
        (out_dir / "error.txt").write_text(traceback.format_exc())
        first = str(error).splitlines()[0] if str(error) else ""
        result.status, result.reason = "failed", f"{type(error).__name__}: {first} (traceback: {out_dir / 'error.txt'})"
    finally:
        logger.removeHandler(handler)
        handler.close()
    result.seconds = round(time.perf_counter() - start, 1)
    (out_dir / JOB_RESULT).write_text(json.dumps(asdict(result), indent=1))
    return result


def count_attempts(out_dir: Path, batch_id: str) -> int:
    """Starts of a job in this invocation of the sweep (``batch_id``) — more than one: Ray retried it."""
    log_path = Path(out_dir) / "attempts.log"
    lines = log_path.read_text().splitlines() if log_path.is_file() else []
    return sum(line.split(" ", 1)[0] == batch_id for line in lines)


def _node_name() -> str:
    import ray

    node = ray.get_runtime_context().get_node_id() if ray.is_initialized() else ""
    try:
        ip = ray.util.get_node_ip_address()
    except Exception:  # noqa: BLE001 - outside Ray
        ip = ""
    return f"{socket.gethostname()} {ip} {node[:8]}".strip()


def finished_result(job: JobSpec) -> JobResult | None:
    """The stored result of a job that finished with the same overrides (a rerun skips it), else None."""
    path = Path(job.out_dir) / JOB_RESULT
    if not path.is_file():
        return None
    try:
        stored = JobResult(**json.loads(path.read_text()))
    except (ValueError, TypeError):
        return None
    return stored if stored.status == "done" and stored.overrides == job.overrides else None


def run_batch(jobs: list[JobSpec], cpus_per_job: int, memory_gb: float, retries: int,
              echo=print) -> list[JobResult]:
    """Submit every unfinished job as a Ray task (Ray must be running) and collect the results in job
    order; finished jobs of an earlier run of the same sweep are kept as they are."""
    import ray

    task = ray.remote(num_cpus=cpus_per_job, memory=int(memory_gb * 2 ** 30), max_retries=retries,
                      retry_exceptions=False)(run_job)
    results: dict[int, JobResult] = {}
    pending = {}
    batch_id = f"{socket.gethostname()}-{os.getpid()}-{time.time():.0f}"
    for job in jobs:
        kept = finished_result(job)
        if kept is not None:
            results[job.index] = kept
            echo(f"job {job.index}: done in an earlier run, kept ({' '.join(job.overrides)})")
        else:
            pending[task.remote(job, cpus_per_job, batch_id)] = job
    echo(f"{len(pending)} job(s) submitted, {len(results)} kept; {cpus_per_job} CPU(s) per job, "
         f"cluster CPUs {ray.cluster_resources().get('CPU', 0):g}")
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(ready[0])
            try:
                result = ray.get(ready[0])
            except Exception as error:  # noqa: BLE001 - retries used up (node lost each time), or Ray failed
                first = str(error).strip().splitlines()[0] if str(error).strip() else ""
                result = JobResult(job.index, job.input, job.overrides, status="failed",
                                   reason=f"{type(error).__name__}: {first}"[:300])
                result.attempts = count_attempts(Path(job.out_dir), batch_id)
            results[job.index] = result
            echo(f"job {job.index}: {result.status}" + (f" ({result.reason})" if result.reason else "")
                 + f", {result.seconds:.0f} s on {result.node or '?'}")
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        for job in pending.values():
            results.setdefault(job.index, JobResult(job.index, job.input, job.overrides, reason="interrupted"))
        raise
    return [results[job.index] for job in jobs]


COLUMNS = ("job", "input", "overrides", "node", "status", "attempts", "seconds", "R_err_deg", "T_err_mm", "CD_mm",
           "reason")


def common_overrides(results: list[JobResult]) -> list[str]:
    """The overrides every job shares (the summary names them once, and per job only what varies)."""
    shared = [o for o in results[0].overrides if all(o in r.overrides for r in results)] if results else []
    return [o for o in shared if not o.startswith("input=") or len(results) == 1]


def summary_rows(results: list[JobResult]) -> list[dict]:
    rows = []
    common = common_overrides(results)
    for r in results:
        varied = [o for o in r.overrides if not o.startswith("input=") and o not in common]
        rows.append({"job": r.index, "input": r.input, "overrides": " ".join(varied), "node": r.node,
                     "status": r.status + (" (retried)" if r.attempts > 1 else ""), "attempts": r.attempts,
                     "seconds": f"{r.seconds:.1f}",
                     **{k: f"{r.metrics[k]:.2f}" if k in r.metrics else "" for k in ("R_err_deg", "T_err_mm", "CD_mm")},
                     "reason": r.reason})
    return rows


def write_summary(sweep_dir: Path, results: list[JobResult]) -> str:
    """``summary.csv`` and ``summary.md`` in the sweep folder; returns the markdown table."""
    rows = summary_rows(results)
    with open(sweep_dir / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    common = common_overrides(results)
    lines = [f"every job: {' '.join(common)}", ""] if common else []
    lines += ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(str(row[c]).replace("|", "/") for c in COLUMNS) + " |" for row in rows]
    table = "\n".join(lines) + "\n"
    (sweep_dir / "summary.md").write_text(table)
    return table


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gtr batch", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="the sweep folder (job k runs in OUT/k)")
    p.add_argument("--cpus-per-job", type=int, default=1)
    p.add_argument("--memory-gb", type=float, default=3.0, help="memory Ray reserves per job")
    p.add_argument("--retries", type=int, default=2, help="re-runs of a job whose worker or node died")
    p.add_argument("--address", default=None,
                   help="a running Ray cluster (HOST:PORT, auto, ray://...); default: a private local instance "
                        "(or RAY_ADDRESS)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the private local instance (default: all)")
    p.add_argument("overrides", nargs="+", help="gtr overrides; a comma-separated value is a sweep axis")
    return p


def main(argv: list[str]) -> int:
    from omegaconf import OmegaConf

    from workflows.app import report_error
    from workflows.runlock import install_stop_handlers, interruption
    from workflows.runtime import ensure_ray

    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        jobs = plan_jobs(args.out.resolve(), [absolute_inputs(o) for o in args.overrides])
        ensure_ray(OmegaConf.create({"address": args.address, "num_cpus": args.num_cpus,
                                     "include_dashboard": False, "connect_timeout_s": 10.0}))
    except GtrError as error:
        report_error(error)
        return 2
    install_stop_handlers()
    start = time.perf_counter()
    try:
        results = run_batch(jobs, args.cpus_per_job, args.memory_gb, args.retries)
    except BaseException as error:  # noqa: BLE001
        stop = interruption(error)
        if stop is None:
            raise
        print(f"gtr batch: interrupted ({stop}); run the same command to resume (finished jobs are kept)",
              file=sys.stderr)
        _shutdown()
        return stop.exit_code
    table = write_summary(args.out, results)
    print(table, end="")
    failed = sum(r.status != "done" for r in results)
    print(f"{len(results) - failed} of {len(results)} job(s) done, {failed} failed; {time.perf_counter() - start:.1f} s; "
          f"{args.out / 'summary.md'}")
    _shutdown()
    return 1 if failed else 0


def _shutdown() -> None:
    import ray

    if ray.is_initialized():
        ray.shutdown()
