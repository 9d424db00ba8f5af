"""`gtr bench` end to end on a tiny configuration: sequences, Hydra multirun, baseline, table."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

GTR = str(Path(sys.executable).with_name("gtr"))


@pytest.mark.parametrize("jobs", ["1", "2"])  # 2: the runs are `gtr batch` jobs on a private 2-CPU Ray
def test_bench_prints_the_table(tmp_path, jobs):
    proc = subprocess.run([GTR, "bench", "--out", str(tmp_path / "bench"), "--objects", "box,dino", "--noise", "none",
                           "--frames", "6", "--jobs", jobs], capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = (tmp_path / "bench" / "results.md").read_text()
    assert "| gtr tracker=auto refine=icp (defaults) | none |" in table
    assert "| open3d RGB-D odometry (frame-to-frame) | none |" in table
    assert "box R° / T mm / CD mm" in table and "dino R° / T mm / CD mm" in table
    rows = json.loads((tmp_path / "bench" / "results.json").read_text())
    assert {r["sequence"] for r in rows} == {"box_none", "dino_none"} and len(rows) == 4
    assert all(r["R_err_deg"] is not None for r in rows)
    assert "Tracking speed" in proc.stdout


def test_bench_generates_ycb_sequences_from_the_mesh_folder(tmp_path, shared_data):
    import argparse

    from workflows.bench import generate, sequence_name

    args = argparse.Namespace(objects="ycb:TomatoSoupCan", noise="none", frames=3, seeds="0", out=tmp_path,
                              ycb_dir=str(shared_data / "ycb"))
    (folder,) = generate(args)
    assert folder.name == sequence_name("ycb:TomatoSoupCan", "none") == "ycb-TomatoSoupCan_none"
    assert (folder / "synth.json").is_file() and len(list((folder / "rgb").iterdir())) == 3


def test_several_seeds_give_tables_per_seed_and_their_mean():
    from workflows.bench import end_of_turn_table, seed_list, sequence_name, table

    assert sequence_name("box", "real") == "box_real" and sequence_name("box", "real", 2) == "box_real_seed2"
    assert seed_list("0,2,2") == [0, 2]
    rows = [{"config": "pgo=on", "sequence": sequence_name("box", "none", seed), "R_err_deg": r, "T_err_mm": t,
             "CD_mm": cd, "R_end_turn_deg": end}
            for seed, r, t, cd, end in [(0, 0.10, 1.0, 0.4, 0.02), (2, 0.30, 3.0, 0.6, 0.08)]]
    assert "| gtr pgo=on | none | 0.10 / 1.00 / 0.40 | 0.10 / 1.00 |" in table(rows, ["box"], ["none"], [0])
    assert "| gtr pgo=on | none | 0.30 / 3.00 / 0.60 | 0.30 / 3.00 |" in table(rows, ["box"], ["none"], [2])
    assert "| gtr pgo=on | none | 0.20 / 2.00 / 0.50 | 0.20 / 2.00 |" in table(rows, ["box"], ["none"], [0, 2])
    assert "| pgo=on | 0.05 |" in end_of_turn_table(rows, ["box"], ["none"], [0, 2])
    assert end_of_turn_table([{**r, "R_end_turn_deg": None} for r in rows], ["box"], ["none"]) == ""


def test_heldout_protocol_tables_baselines_and_resume(tmp_path):
    """The randomised protocol on one tiny sequence: gtr and both baselines in one table, a plot, a
    cache that a second run reuses."""
    out = tmp_path / "heldout"
    command = [GTR, "bench", "--split", "heldout", "--out", str(out), "--objects", "drill", "--noise", "none",
               "--frames", "12", "--turn-deg", "40", "--tilt-deg", "10", "--width", "240", "--height", "180",
               "--max-seeds", "1", "--masks", "per_frame,first", "--perturb", "1"]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = (out / "heldout.md").read_text()
    for method in ("| gtr |", "| gtr [first mask] |", "| open3d RGB-D odometry |", "| open3d point-to-plane ICP |"):
        assert method in table
    assert "seeds 2000–2000" in table and (out / "heldout.png").is_file()
    rows = json.loads((out / "heldout.json").read_text())["heldout"]
    gtr_row = next(r for r in rows if r["method"] == "gtr")
    assert gtr_row["R_err_deg"] < 2.0 and gtr_row["CD_mm"] is not None and 0 < gtr_row["confidence_median"] <= 1
    first = next(r for r in rows if r["method"] == "gtr [first mask]")  # frame 0's mask only, the rest propagated
    assert len(first["mask_IoU"]) == 11 and np.nanmedian(first["mask_IoU"]) > 0.9 and first["R_err_deg"] < 2.0
    assert "mask_IoU" not in gtr_row
    # --perturb 1: each gtr method once more with frame 0's mask one pixel short, and the spread table
    short = next(r for r in rows if r["method"] == "gtr [mask -1 px #1]")
    assert abs(short["R_err_deg"] - gtr_row["R_err_deg"]) < 1.0  # a textured drill: the pixel changes little
    assert any(r["method"] == "gtr [first mask] [mask -1 px #1]" for r in rows)
    spread = abs(short["R_err_deg"] - gtr_row["R_err_deg"])
    assert "One pixel less in frame 0's mask" in table and f"| heldout | drill | gtr | 1 | {spread:.2f} |" in table
    info = json.loads(next((out / "data").iterdir()).joinpath("synth.json").read_text())
    assert info["spec"]["variety"] == "random" and info["scene"]["table"]
    again = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert again.returncode == 0 and json.loads((out / "heldout.json").read_text())["heldout"] == rows


def test_heldout_cases_run_as_ray_tasks_give_the_same_rows(tmp_path):
    common = ["bench", "--split", "heldout", "--objects", "box", "--noise", "none", "--frames", "8", "--turn-deg", "30",
              "--tilt-deg", "10", "--width", "160", "--height", "120", "--max-seeds", "2", "--no-baseline"]
    rows = {}
    for jobs in ("1", "2"):
        out = tmp_path / f"jobs{jobs}"
        proc = subprocess.run([GTR, *common, "--out", str(out), "--jobs", jobs], capture_output=True, text=True,
                              timeout=600, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr[-3000:]
        rows[jobs] = json.loads((out / "heldout.json").read_text())["heldout"]
    assert [r["sequence"] for r in rows["2"]] == [r["sequence"] for r in rows["1"]] == ["box_none_none_s2000",
                                                                                      "box_none_none_s2001"]
    for key in ("R_err_deg", "T_err_mm", "CD_mm"):
        assert [r[key] for r in rows["2"]] == pytest.approx([r[key] for r in rows["1"]], abs=1e-9)


def test_one_pixel_short_removes_exactly_the_kth_pixel():
    from workflows.heldout import one_pixel_short

    mask = np.zeros((5, 6), bool)
    mask[1:4, 2:5] = True
    short = one_pixel_short(mask, 2)
    assert np.count_nonzero(mask ^ short) == 1 and not short[1, 3] and mask[1, 3]


def test_a_cached_sequence_of_another_renderer_version_is_stale(tmp_path):
    """The held-out bench regenerates a cached sequence that an older renderer drew (session 19's shading
    fix): version 1 or no version is stale, the current one is not, a missing folder is simply absent."""
    from gtr.synth.generate import RENDERER_VERSION
    from workflows.heldout import _stale

    assert not _stale(tmp_path / "missing")
    for info, stale in (({}, True), ({"renderer": {"version": 1}}, True),
                        ({"renderer": {"version": RENDERER_VERSION}}, False)):
        (tmp_path / "synth.json").write_text(json.dumps(info))
        assert _stale(tmp_path) == stale, info


def test_a_cached_gtr_row_is_tied_to_the_settings_it_ran_with():
    """The held-out bench reuses a cached gtr row only under the same tracker settings: the spin graph's
    default (on since session 20) or any knob changes the digest; the same overrides give the same one."""
    from workflows.heldout import composed_config, settings_digest

    defaults = settings_digest(composed_config([]))
    assert defaults == settings_digest(composed_config([]))
    assert defaults != settings_digest(composed_config(["spin=off"]))
    assert defaults != settings_digest(composed_config(["refine.spin_scan_deg=4.0"]))


def test_the_baseline_count_is_only_given_where_a_baseline_ran():
    from workflows.heldout import BASELINES, split_table

    def row(method, seq, r):
        return {"method": method, "sequence": seq, "noise": "none", "occluder": "none", "object": "can",
                "R_err_deg": r, "T_err_mm": 1.0}

    gtr = [row("gtr", "a", 3.0), row("gtr", "b", 1.0)]
    alone = split_table(gtr, "heldout", ["can"], ["none"], ["none"])
    assert alone.splitlines()[-1].endswith("| – |")  # --no-baseline: nothing was compared
    beside = split_table(gtr + [row(BASELINES[0], "a", 1.5), row(BASELINES[1], "a", 1.9)], "heldout", ["can"],
                         ["none"], ["none"])
    assert "| gtr | 2 |" in beside and beside.splitlines()[2].endswith("| 1 of 1 |")  # only "a" had baselines
