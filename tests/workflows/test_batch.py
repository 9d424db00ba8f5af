"""`gtr batch` (issue 17): a sweep as Ray jobs on an embedded 2-CPU Ray — failures isolated, one summary,
finished jobs kept on a rerun, the same poses as a plain run."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gtr.errors import GtrError
from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.synth.trajectory import TurntableTrajectory
from workflows.batch import cap_threads, expand_sweep, plan_jobs

GTR = str(Path(sys.executable).with_name("gtr"))
TINY = ["recon=keyframe_tsdf", "progress=false", "recon.texture.size_px=256"]


def test_a_comma_value_is_a_sweep_axis_and_a_list_is_one_value():
    jobs = expand_sweep(["input=a,b", "tracker=auto,points", "tracker.icp_distances_m=[0.01,0.004]"])
    assert jobs == [["input=a", "tracker=auto", "tracker.icp_distances_m=[0.01,0.004]"],
                    ["input=a", "tracker=points", "tracker.icp_distances_m=[0.01,0.004]"],
                    ["input=b", "tracker=auto", "tracker.icp_distances_m=[0.01,0.004]"],
                    ["input=b", "tracker=points", "tracker.icp_distances_m=[0.01,0.004]"]]


def test_a_sweep_folder_keeps_its_job_list(tmp_path):
    jobs = plan_jobs(tmp_path, ["input=a,b", "tracker=auto"])
    assert [Path(j.out_dir).name for j in jobs] == ["0", "1"] and jobs[1].input == "b"
    assert plan_jobs(tmp_path, ["input=a,b", "tracker=auto"])[1].overrides == jobs[1].overrides  # the same sweep
    with pytest.raises(GtrError, match="holds another sweep"):
        plan_jobs(tmp_path, ["input=a,c", "tracker=auto"])
    with pytest.raises(GtrError, match="needs input="):
        plan_jobs(tmp_path / "other", ["tracker=auto"])


def test_threads_are_capped_to_the_jobs_cpus():
    import cv2
    import torch

    before = torch.get_num_threads(), cv2.getNumThreads()
    try:
        cap_threads(1)
        assert torch.get_num_threads() == 1 and cv2.getNumThreads() == 1
    finally:
        torch.set_num_threads(before[0])
        cv2.setNumThreads(before[1])


def _summary(sweep: Path) -> list[dict]:
    with open(sweep / "summary.csv") as f:
        return list(csv.DictReader(f))


def _poses(folder: Path) -> np.ndarray:
    return np.stack([np.loadtxt(p) for p in sorted((folder / "ob_in_cam").glob("*.txt"))])


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> tuple[list[Path], Path]:
    """Two tiny sequences and a folder that is not one."""
    root = tmp_path_factory.mktemp("batch_inputs")
    trajectory = TurntableTrajectory(turn_deg=30.0, tilt_deg=10.0)
    good = [generate_sequence(SynthSpec(object=name, frames=8, width=160, height=120, trajectory=trajectory),
                              root / name) for name in ("box", "can")]
    (root / "bad").mkdir()
    return good, root / "bad"


def test_a_sweep_with_a_bad_input_finishes_the_others_and_a_rerun_keeps_them(tmp_path, inputs):
    good, bad = inputs
    sweep = tmp_path / "sweep"
    command = [GTR, "batch", "--out", str(sweep), "--num-cpus", "2",
               f"input={good[0]},{bad},{good[1]}", *TINY]
    first = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert first.returncode == 1, first.stderr[-3000:]
    rows = _summary(sweep)
    assert [r["status"] for r in rows] == ["done", "failed", "done"], rows
    assert "missing folder" in rows[1]["reason"] and str(bad) in rows[1]["reason"]
    assert rows[0]["R_err_deg"] and rows[0]["node"] and rows[0]["attempts"] == "1"
    assert "2 of 3 job(s) done, 1 failed" in first.stdout
    # A job's run folder is what `gtr input=... output=...` makes, with the same poses.
    single = tmp_path / "single"
    subprocess.run([GTR, f"input={good[0]}", f"output={single}", *TINY], check=True, capture_output=True,
                   timeout=600, cwd=tmp_path)
    np.testing.assert_allclose(_poses(sweep / "0"), _poses(single), atol=1e-9)
    # The same command again: finished jobs are kept (their timings untouched), the bad one fails again.
    stamp = (sweep / "0" / "timings.json").stat().st_mtime_ns
    second = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert second.returncode == 1, second.stderr[-3000:]
    assert "job 0: done in an earlier run, kept" in second.stdout and "job 2: done in an earlier run, kept" in second.stdout
    assert (sweep / "0" / "timings.json").stat().st_mtime_ns == stamp
    assert [r["status"] for r in _summary(sweep)] == ["done", "failed", "done"]


def test_a_hydra_multirun_with_a_bad_input_runs_every_job_into_its_numbered_folder(tmp_path, inputs):
    good, bad = inputs
    sweep = tmp_path / "multirun"
    result = subprocess.run([GTR, "-m", f"input={good[0]},{bad},{good[1]}", f"hydra.sweep.dir={sweep}", *TINY],
                            capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert result.returncode == 1, result.stderr[-3000:]
    assert (sweep / "0" / "mesh.ply").is_file() and (sweep / "2" / "mesh.ply").is_file()
    assert not (sweep / "1" / "mesh.ply").exists()
    assert "1 sweep job(s) failed" in result.stderr and f"job 1 (input={bad}" in result.stderr
    assert "Traceback" not in result.stderr
