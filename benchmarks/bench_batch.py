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
import os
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
    p.add_argument("--kill-after-s", type=float, default=8.0)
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

    sequential = out / "sequential"
    start = time.perf_counter()
    result = run([GTR, "-m", *sweep, f"hydra.sweep.dir={sequential}"])
    t_seq = time.perf_counter() - start
    assert result.returncode == 0, result.stderr[-3000:]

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
        start = time.perf_counter()
        result = run([*batch, "--out", str(clean), *sweep])
        t_cluster = time.perf_counter() - start
        print(result.stdout[-4000:], result.stderr[-2000:])
        assert result.returncode == 0, result.stderr[-3000:]

        killed = out / "cluster_node_killed"
        start = time.perf_counter()
        proc = subprocess.Popen([*batch, "--out", str(killed), *sweep], text=True, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
        time.sleep(args.kill_after_s)
        for pid in second:
            os.kill(pid, signal.SIGKILL)   # the second node's raylet: its workers and running jobs die with it
        stdout, stderr = proc.communicate(timeout=3600)
        t_killed = time.perf_counter() - start
        print(stdout[-4000:], stderr[-2000:])
        assert proc.returncode == 0, stderr[-3000:]
    finally:
        run([RAY, "stop", "--force"])

    rows_clean, rows_killed = summary(clean), summary(killed)
    delta = max(float(np.abs(poses(clean / r["job"]) - poses(killed / r["job"])).max()) for r in rows_clean)
    nodes = sorted({r["node"] for r in rows_clean})
    retried = [r["job"] for r in rows_killed if int(r["attempts"]) > 1]
    print()
    print(f"| sweep ({len(rows_clean)} jobs: {len(CLASSES)} sequences x 2 configs, {args.frames} frames 320x240, "
          f"recon=keyframe_tsdf) | wall s | ratio |")
    print("|---|---|---|")
    print(f"| sequential `gtr -m` (basic launcher, whole machine per job) | {t_seq:.1f} | 1.00 |")
    print(f"| `gtr batch` on 2 nodes x 1 CPU (loopback cluster) | {t_cluster:.1f} | {t_cluster / t_seq:.2f} |")
    print(f"| `gtr batch`, second node killed after {args.kill_after_s:g} s | {t_killed:.1f} | {t_killed / t_seq:.2f} |")
    print()
    print(f"nodes that ran jobs (clean run): {len(nodes)}: " + "; ".join(nodes))
    for node in nodes:
        print(f"  {node}: jobs " + ",".join(r["job"] for r in rows_clean if r["node"] == node))
    print(f"node killed: all {sum(r['status'].startswith('done') for r in rows_killed)} of {len(rows_killed)} jobs done; "
          f"retried: {','.join(retried) or 'none'}; poses vs the clean cluster run: max |Δ| = {delta:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
