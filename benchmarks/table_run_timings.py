"""Per-stage seconds of finished runs (their ``timings.json``), grouped by the Hydra overrides that differ,
with per-group medians and the ratio between two groups (issue 20).

    .venv/bin/python benchmarks/table_run_timings.py OUT/runs --key recon.gaussians.init_voxel_m

OUT/runs is a ``gtr bench`` (Hydra multirun) folder: one numbered run folder per (sequence × config), each
with ``timings.json``, ``metrics.json`` and ``.hydra/overrides.yaml``. ``--key`` names the override that
tells the settings apart; the first value met is the "before" group, the second the "after" one.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import yaml

STAGES = ("ray_init_s", "ingest_s", "track_s", "spin_graph_s", "gs_fit_s", "gs_views_s", "fuse_s", "texture_s",
          "report_s", "total_s", "track_fps")


def read_runs(folder: Path, key: str) -> list[dict]:
    rows = []
    for job in sorted((p for p in folder.iterdir() if p.name.isdigit()), key=lambda p: int(p.name)):
        if not (job / "timings.json").is_file():
            continue
        overrides = dict(o.split("=", 1) for o in yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text()))
        timings = json.loads((job / "timings.json").read_text())
        metrics = json.loads((job / "metrics.json").read_text()) if (job / "metrics.json").is_file() else {}
        rows.append({"run": job.name, "sequence": Path(overrides.get("input", "?")).name,
                     "setting": overrides.get(key, "(default)"), **timings["stages_s"],
                     "keyframes": timings.get("keyframes"), "R_err_deg": metrics.get("R_err_deg"),
                     "CD_mm": metrics.get("CD_mm")})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path)
    parser.add_argument("--key", required=True, help="the Hydra override that tells the settings apart")
    args = parser.parse_args()
    rows = read_runs(args.runs, args.key)
    if not rows:
        raise SystemExit(f"{args.runs}: no finished run folder (timings.json) found")
    columns = [c for c in STAGES if any(c in r for r in rows)] + ["R_err_deg", "CD_mm"]
    print("| sequence | " + args.key + " | keyframes | " + " | ".join(columns) + " |")
    print("|---" * (3 + len(columns)) + "|")
    for r in rows:
        cells = ["" if r.get(c) is None else f"{r[c]:.2f}" for c in columns]
        print(f"| {r['sequence']} | {r['setting']} | {r['keyframes']} | " + " | ".join(cells) + " |")
    settings = list(dict.fromkeys(r["setting"] for r in rows))
    print("\n| stage | " + " | ".join(f"median, {s}" for s in settings)
          + (" | ratio first / second |" if len(settings) == 2 else " |"))
    print("|---" * (2 + len(settings) + (len(settings) == 2)) + "|")
    for c in columns:
        medians = []
        for s in settings:
            values = [r[c] for r in rows if r["setting"] == s and r.get(c) is not None]
            medians.append(statistics.median(values) if values else float("nan"))
        ratio = f" | {medians[0] / medians[1]:.2f}" if len(settings) == 2 and medians[1] else ""
        print(f"| {c} | " + " | ".join(f"{m:.2f}" for m in medians) + ratio + " |")


if __name__ == "__main__":
    main()
