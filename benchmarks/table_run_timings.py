"""Per-stage seconds of a ``gtr bench`` run's jobs (their ``timings.json``), grouped by configuration, with
per-configuration medians and the ratio between two configurations (issue 20).

    .venv/bin/python benchmarks/table_run_timings.py OUT/runs

OUT/runs is a ``gtr bench`` (Hydra multirun) folder, read with ``workflows.bench.collect``: one numbered run
folder per (sequence × configuration). With a ``--sweep KEY=A,B`` the first configuration met is the
"before" one and the second the "after" one.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from workflows.bench import collect  # noqa: E402

STAGES = ("ray_init_s", "ingest_s", "track_s", "spin_graph_s", "gs_fit_s", "gs_views_s", "fuse_s", "texture_s",
          "report_s", "total_s", "track_fps")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path)
    args = parser.parse_args()
    rows = [{**r["stages_s"], **r} for r in collect(args.runs)]
    if not rows:
        raise SystemExit(f"{args.runs}: no finished run folder (metrics.json and timings.json) found")
    columns = [c for c in STAGES if any(c in r for r in rows)] + ["R_err_deg", "CD_mm"]
    print("| sequence | configuration | keyframes | " + " | ".join(columns) + " |")
    print("|---" * (3 + len(columns)) + "|")
    for r in rows:
        cells = ["" if r.get(c) is None else f"{r[c]:.2f}" for c in columns]
        print(f"| {r['sequence']} | {r['config']} | {r['keyframes']} | " + " | ".join(cells) + " |")
    configs = list(dict.fromkeys(r["config"] for r in rows))
    print("\n| stage | " + " | ".join(f"median, {c}" for c in configs)
          + (" | ratio first / second |" if len(configs) == 2 else " |"))
    print("|---" * (2 + len(configs) + (len(configs) == 2)) + "|")
    for c in columns:
        medians = []
        for config in configs:
            values = [r[c] for r in rows if r["config"] == config and r.get(c) is not None]
            medians.append(statistics.median(values) if values else float("nan"))
        ratio = f" | {medians[0] / medians[1]:.2f}" if len(configs) == 2 and medians[1] else ""
        print(f"| {c} | " + " | ".join(f"{m:.2f}" for m in medians) + ratio + " |")


if __name__ == "__main__":
    main()
