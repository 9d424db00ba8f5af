"""Benchmark: seconds to generate a 120-frame 640x480 synthetic sequence, per object and noise model.

    .venv/bin/python benchmarks/bench_synth.py [--frames 120] [--repeats 1] [--objects box,can,...]

Prints a table; the issue's target is <= 60 s per 120-frame sequence on the 2-core machine.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.synth.objects import PROCEDURAL_OBJECTS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--objects", default=",".join(PROCEDURAL_OBJECTS))
    parser.add_argument("--noise", default="none,real")
    args = parser.parse_args()
    print("| object | noise | frames | median s | frames/s |")
    print("|---|---|---|---|---|")
    worst = 0.0
    for noise in args.noise.split(","):
        for name in args.objects.split(","):
            times = []
            for repeat in range(args.repeats):
                with tempfile.TemporaryDirectory() as tmp:
                    start = time.perf_counter()
                    generate_sequence(SynthSpec(object=name, frames=args.frames, noise=noise, seed=repeat),
                                      Path(tmp) / name, progress=False)
                    times.append(time.perf_counter() - start)
            median = statistics.median(times)
            worst = max(worst, median)
            print(f"| {name} | {noise} | {args.frames} | {median:.1f} | {args.frames / median:.1f} |", flush=True)
    print(f"\nslowest sequence: {worst:.1f} s (target <= 60 s)")


if __name__ == "__main__":
    main()
