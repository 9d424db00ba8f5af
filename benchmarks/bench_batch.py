"""Benchmark: `gtr batch` on a real two-node Ray cluster on this machine against the sequential sweep (issue 17).

    .venv/bin/python benchmarks/bench_batch.py --out runs/bench_batch [--frames 30] [--port 6390]

1. Generates six sequences (the six classes, ``--frames`` frames at 320x240).
2. Sequential: ``gtr -m input=A,..,F tracker=auto,dense hydra.sweep.dir=...`` (Hydra's basic launcher,
   one job after another, each with the whole machine) — wall time.
3. Cluster: ``ray start --head`` and a second ``ray start --address=...`` node, both on 127.0.0.1 with
   ``--num-cpus=1``; ``gtr batch --address 127.0.0.1:PORT`` runs the same 12 jobs — wall time, which node
   ran each job, the ratio to (2).
4. The same sweep again into a fresh folder, with the second node's raylet killed once its first job
   has run for a few seconds: every job must finish; the summary names the retried jobs; the poses are
   compared with (3) (max |Δ| over every frame of every job).
Prints one table; the cluster is stopped at the end (``ray stop`` — only this benchmark's nodes run here).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

BIN = Path(sys.executable).parent
GTR, RAY = str(BIN / "gtr"), str(BIN / "ray")
CLASSES = ("box", "can", "bottle", "spray", "drill", "dino")


def run(args: list[str], **kw) -> subprocess.CompletedProcess:
    print("$", " ".join(args), flush=True)
    return subprocess.run(args, text=True, capture_output=True, **kw)


def raylets() -> list[int]:
    out = subprocess.run(["pgrep", "-f", "raylet/raylet"], text=True, capture_output=True).stdout.split()
    return sorted(int(p) for p in out)


def poses(folder: Path) -> np.ndarray:
    return np.stack([np.loadtxt(p) for p in sorted((folder / "ob_in_cam").glob("*.txt"))])


def summary(folder: Path) -> list[dict]:
    with open(folder / "summary.csv") as f:
        return list(csv.DictReader(f))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("runs/bench_batch"))
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--port", type=int, default=6390)
    p.add_argument("--kill-after-s", type=float, default=5.0, help="seconds into the first jobs")
    p.add_argument("--reuse", action="store_true",
                   help="keep the sequential and clean cluster sweeps already in OUT (their wall times from "
                        "OUT/times.json); redo only the failure scenarios")
    args = p.parse_args()
    out = args.out.resolve()
    data = out / "data"
    inputs = []
    for name in CLASSES:
        seq = data / name
        if not (seq / "cam_K.txt").is_file():
            run([GTR, "synth", "--object", name, "--frames", str(args.frames), "--width", "320", "--height", "240",
                 "--out", str(seq)], check=True)
        inputs.append(str(seq))
    sweep = [f"input={','.join(inputs)}", "tracker=auto,dense", "recon=keyframe_tsdf", "progress=false"]

    times_path = out / "times.json"
    times = json.loads(times_path.read_text()) if args.reuse and times_path.is_file() else {}
    sequential = out / "sequential"
    if "sequential" not in times:
        shutil.rmtree(sequential, ignore_errors=True)
        start = time.perf_counter()
        result = run([GTR, "-m", *sweep, f"hydra.sweep.dir={sequential}"])
        times["sequential"] = time.perf_counter() - start
        assert result.returncode == 0, result.stderr[-3000:]
    t_seq = times["sequential"]

    address = f"127.0.0.1:{args.port}"
    run([RAY, "stop", "--force"])
    common = ["--num-cpus=1", "--node-ip-address=127.0.0.1", "--disable-usage-stats"]
    run([RAY, "start", "--head", f"--port={args.port}", "--include-dashboard=false", *common], check=True)
    head = raylets()
    run([RAY, "start", f"--address={address}", *common], check=True)
    second = [pid for pid in raylets() if pid not in head]
    try:
        batch = [GTR, "batch", "--address", address, "--cpus-per-job", "1"]
        clean = out / "cluster"
        if "cluster" not in times:
            shutil.rmtree(clean, ignore_errors=True)
            start = time.perf_counter()
            result = run([*batch, "--out", str(clean), *sweep])
            times["cluster"] = time.perf_counter() - start
            print(result.stdout[-4000:], result.stderr[-2000:])
            assert result.returncode == 0, result.stderr[-3000:]
        t_cluster = times["cluster"]
        times_path.write_text(json.dumps(times))

        killed = out / "cluster_node_killed"
        shutil.rmtree(killed, ignore_errors=True)
        start = time.perf_counter()
        proc = subprocess.Popen([*batch, "--out", str(killed), *sweep], text=True, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
        deadline = time.time() + 600  # both nodes busy with a job, then a few seconds into it
        while sum((killed / str(k) / "attempts.log").is_file() for k in range(12)) < 2 and time.time() < deadline:
            time.sleep(0.5)
        time.sleep(args.kill_after_s)
        for pid in second:
            os.kill(pid, signal.SIGKILL)   # the second node's raylet: its workers and running jobs die with it
        stdout, stderr = proc.communicate(timeout=3600)
        t_killed = time.perf_counter() - start
        print(stdout[-4000:], stderr[-2000:])
        assert proc.returncode == 0, stderr[-3000:]
        run([RAY, "start", f"--address={address}", *common], check=True)  # the second node back

        # The driver killed (kill -9) once some jobs have finished, then the same command again.
        resumed = out / "cluster_driver_killed"
        shutil.rmtree(resumed, ignore_errors=True)
        proc = subprocess.Popen([*batch, "--out", str(resumed), *sweep], text=True, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
        deadline = time.time() + 1800
        while sum((resumed / str(k) / "job.json").is_file() for k in range(12)) < 4 and time.time() < deadline:
            time.sleep(1)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        finished_before = sorted(k for k in range(12) if (resumed / str(k) / "job.json").is_file())
        start = time.perf_counter()
        again = run([*batch, "--out", str(resumed), *sweep])
        t_resumed = time.perf_counter() - start
        assert again.returncode == 0, again.stderr[-3000:]
        kept = sorted(int(line.split()[1].rstrip(":")) for line in again.stdout.splitlines() if "earlier run, kept" in line)
    finally:
        run([RAY, "stop", "--force"])

    rows_clean, rows_killed = summary(clean), summary(killed)
    delta = max(float(np.abs(poses(clean / r["job"]) - poses(killed / r["job"])).max()) for r in rows_clean)
    delta_sequential = max(float(np.abs(poses(clean / r["job"]) - poses(sequential / r["job"])).max())
                           for r in rows_clean)
    delta_resumed = max(float(np.abs(poses(clean / r["job"]) - poses(resumed / r["job"])).max()) for r in rows_clean)
    nodes = sorted({r["node"] for r in rows_clean})
    retried = [r["job"] for r in rows_killed if int(r["attempts"]) > 1]
    print()
    print(f"| sweep ({len(rows_clean)} jobs: {len(CLASSES)} sequences x 2 configs, {args.frames} frames 320x240, "
          f"recon=keyframe_tsdf) | wall s | ratio |")
    print("|---|---|---|")
    print(f"| sequential `gtr -m` (basic launcher, whole machine per job) | {t_seq:.1f} | 1.00 |")
    print(f"| `gtr batch` on 2 nodes x 1 CPU (loopback cluster) | {t_cluster:.1f} | {t_cluster / t_seq:.2f} |")
    print(f"| `gtr batch`, second node killed {args.kill_after_s:g} s into its first job | {t_killed:.1f} | {t_killed / t_seq:.2f} |")
    print()
    print(f"poses of the cluster sweep vs the sequential one: max |Δ| = {delta_sequential:.2e}")
    print(f"nodes that ran jobs (clean run): {len(nodes)}: " + "; ".join(nodes))
    for node in nodes:
        print(f"  {node}: jobs " + ",".join(r["job"] for r in rows_clean if r["node"] == node))
    print(f"node killed: all {sum(r['status'].startswith('done') for r in rows_killed)} of {len(rows_killed)} jobs done; "
          f"retried: {','.join(retried) or 'none'}; poses vs the clean cluster run: max |Δ| = {delta:.2e}")
    print(f"driver killed (kill -9) with jobs {finished_before} finished; the rerun kept {kept} and ran the rest "
          f"in {t_resumed:.1f} s; poses vs the clean cluster run: max |Δ| = {delta_resumed:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
