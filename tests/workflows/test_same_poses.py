"""benchmarks/bench_same_poses.py: seed ranges, and a revision's per-case poses cached and read back."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

from gtr.synth.generate import SynthSpec, generate_sequence

REPO = Path(__file__).resolve().parents[2]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_same_poses", REPO / "benchmarks" / "bench_same_poses.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_seed_ranges_are_inclusive_and_mix_with_lists():
    bench = _bench()
    assert bench.parse_seeds("1000-1003") == [1000, 1001, 1002, 1003]
    assert bench.parse_seeds("7,1000-1001,3") == [7, 1000, 1001, 3]
    assert bench.parse_seeds("5") == [5]


def test_a_revisions_poses_are_cached_per_case_and_read_back(tmp_path, capsys):
    bench = _bench()
    data = generate_sequence(SynthSpec(object="box", frames=4, width=160, height=120), tmp_path / "box", progress=False)
    cases = tmp_path / "cases.json"
    cases.write_text(json.dumps([{"name": "bench_box_none_s0", "data": str(data)}]))
    cache = tmp_path / "poses"
    bench._track(REPO, cases, tmp_path / "first.npz", [], cache)
    first = np.load(tmp_path / "first.npz")
    assert (cache / "bench_box_none_s0.npz").is_file()
    assert "bench_box_none_s0__cached" not in first
    # The cached poses come back, marked, instead of a second tracking run.
    with np.load(cache / "bench_box_none_s0.npz") as stored:
        np.savez(cache / "bench_box_none_s0.npz", poses=stored["poses"] + 1.0, fps=stored["fps"])
    bench._track(REPO, cases, tmp_path / "second.npz", [], cache)
    second = np.load(tmp_path / "second.npz")
    assert "cached" in capsys.readouterr().out
    np.testing.assert_array_equal(second["bench_box_none_s0"], first["bench_box_none_s0"] + 1.0)
    assert float(second["bench_box_none_s0__cached"]) == 1.0
    assert first["bench_box_none_s0"].shape == (4, 4, 4)
