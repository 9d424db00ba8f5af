"""Benchmark: pose-graph optimisation seconds on a synthetic turntable loop (2 threads).

    .venv/bin/python benchmarks/bench_pgo.py [--repeats 5]

Rows: keyframes x correspondences per edge; the block solver (the default) end to end, including the
loop-edge verification, and one step of pypose's dense LM on the same problem for the ratio. The
issue's target: <= 1 s for 60 keyframes x 200 correspondences.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import pypose as pp
import torch

from gtr.geometry import geodesic_deg
from gtr.pgo.graph import ReprojectionGraph, optimise_pose_graph
from gtr.synth.posegraph import turntable_graph


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(2)
    print("| keyframes | matches/edge | block LM s (median) | iterations | drift removed | pypose dense LM s per step |")
    print("|---|---|---|---|---|---|")
    for nodes, matches in ((40, 200), (60, 200), (120, 200)):
        data = turntable_graph(nodes=nodes, matches=matches)
        times, result = [], None
        for _ in range(args.repeats):
            start = time.perf_counter()
            result = optimise_pose_graph(data.drifted, data.edges, data.K)
            times.append(time.perf_counter() - start)
        before = np.mean([geodesic_deg(a[:3, :3], b[:3, :3]) for a, b in zip(data.drifted, data.gt)])
        after = np.mean([geodesic_deg(a[:3, :3], b[:3, :3]) for a, b in zip(result.poses, data.gt)])
        dense = "–"
        if nodes <= 60:
            graph = ReprojectionGraph(data.drifted, data.edges[:-1], data.K)
            optimiser = pp.optim.LM(graph, vectorize=True)
            optimiser.jackwargs["strategy"] = "forward-mode"
            start = time.perf_counter()
            optimiser.step(input=None)
            dense = f"{time.perf_counter() - start:.2f}"
        print(f"| {nodes} | {matches} | {statistics.median(times):.3f} | {result.iterations} | "
              f"{100 * (1 - after / before):.0f} % ({before:.2f}° → {after:.2f}°) | {dense} |")


if __name__ == "__main__":
    main()
