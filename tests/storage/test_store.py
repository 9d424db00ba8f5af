"""Run store: round-trip, schema check, resume markers across a process kill."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from storage.store import SCHEMA_VERSION, FrameResult, RunStore, StoreError

IDS = [f"{i:06d}" for i in range(8)]


def make_store(path, n=8, h=24, w=32):
    return RunStore.create(path, IDS[:n], h, w, np.diag([100.0, 100.0, 1.0]), np.tile(np.eye(4), (n, 1, 1)))


def test_round_trip_frames_and_results(tmp_path):
    store = make_store(tmp_path / "run.zarr")
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    depth = rng.integers(0, 2000, (24, 32), dtype=np.uint16)
    mask = rng.random((24, 32)) > 0.5
    store.write_frame(3, rgb, depth, mask)
    store.write_frame(4, rgb, depth, None)
    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.2, 0.5]
    store.write_result(3, FrameResult(pose, keyframe=True, appearance_complexity=4.5,
                                      geometric_complexity=0.12, flags=5, timings_ms={"track": 17.5}))
    again = RunStore.open(tmp_path / "run.zarr", mode="r")
    np.testing.assert_array_equal(again.rgb(3), rgb)
    np.testing.assert_allclose(again.depth_m(3), depth / 1000.0, rtol=1e-6)
    np.testing.assert_array_equal(again.mask(3), mask)
    assert again.mask(4) is None
    result = again.result(3)
    np.testing.assert_array_equal(result.ob_in_cam, pose)
    assert result.keyframe and result.flags == 5 and result.timings_ms == {"track": 17.5}
    assert result.appearance_complexity == pytest.approx(4.5) and result.geometric_complexity == pytest.approx(0.12)
    assert again.result(2) is None and np.isnan(again.poses()[2]).all()
    used_mask, used_pose = again.mask_and_pose(3)   # what the offline stages read
    np.testing.assert_array_equal(used_mask, result.mask)
    np.testing.assert_array_equal(used_pose, pose)
    assert again.mask_and_pose(2) is None
    assert list(again.keyframes()) == [3]
    np.testing.assert_array_equal(again.K, np.diag([100.0, 100.0, 1.0]))
    assert again.gt_poses().shape == (8, 4, 4)
    status = again.status()
    assert status.frames_done == {"ingest": 2, "track": 1}
    assert status.first_missing == {"ingest": 0, "track": 0}


def test_occluder_masks_round_trip_and_are_absent_until_given(tmp_path):
    store = make_store(tmp_path / "run.zarr")
    rgb, depth = np.zeros((24, 32, 3), np.uint8), np.full((24, 32), 500, np.uint16)
    mask = np.zeros((24, 32), bool)
    mask[5:15, 5:15] = True
    store.write_frame(0, rgb, depth, mask)
    store.write_result(0, FrameResult(np.eye(4), mask=mask))
    assert store.occluder(0) is None and store.result(0).occluder is None  # no array until one is seen
    hand = np.zeros((24, 32), bool)
    hand[10:20, 8:30] = True
    store.write_frame(1, rgb, depth, None, occluder=hand)
    store.write_result(1, FrameResult(np.eye(4), mask=mask & ~hand, occluder=hand))
    again = RunStore.open(tmp_path / "run.zarr", mode="r")
    np.testing.assert_array_equal(again.occluder(1), hand)
    assert again.occluder(0) is None  # an all-empty given mask reads as none
    np.testing.assert_array_equal(again.result(1).occluder, hand)
    np.testing.assert_array_equal(again.result(1).mask, mask & ~hand)
    assert not again.result(0).occluder.any()


def test_stage_markers(tmp_path):
    store = make_store(tmp_path / "run.zarr")
    assert not store.stage_done("recon")
    store.mark_stage_done("recon", {"seconds": 1.5})
    store.mark_stage_done("gs_fit")
    assert RunStore.open(tmp_path / "run.zarr").status().stages_done == ["gs_fit", "recon"]
    store.forget_stages(["recon", "never_ran"])
    assert RunStore.open(tmp_path / "run.zarr").status().stages_done == ["gs_fit"]


def test_schema_version_is_checked(tmp_path):
    store = make_store(tmp_path / "run.zarr")
    store.group.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(StoreError, match="schema version"):
        RunStore.open(tmp_path / "run.zarr")


def test_missing_store(tmp_path):
    with pytest.raises(StoreError, match="no run store"):
        RunStore.open(tmp_path / "nothing.zarr")


def test_reopen_with_another_sequence_is_refused(tmp_path):
    make_store(tmp_path / "run.zarr")
    with pytest.raises(StoreError, match="another sequence"):
        RunStore.open_or_create(tmp_path / "run.zarr", IDS[:5], 24, 32, np.eye(3))


WRITER = textwrap.dedent("""
    import sys, numpy as np
    from storage.store import RunStore, FrameResult
    store = RunStore.open(sys.argv[1])
    for i in range(store.n_frames):
        pose = np.eye(4); pose[0, 3] = i
        store.write_frame(i, np.full((24, 32, 3), i, np.uint8), np.full((24, 32), 100 + i, np.uint16), None)
        store.write_result(i, FrameResult(pose, keyframe=i % 2 == 0))
        print(i, flush=True)
        if i == 4:
            import time; time.sleep(60)   # the parent kills us here, between frames
""")


def test_resume_markers_survive_a_kill_between_frames(tmp_path):
    path = tmp_path / "run.zarr"
    make_store(path)
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    deadline = time.time() + 60
    for line in proc.stdout:
        if line.strip() == "4" or time.time() > deadline:
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    store = RunStore.open(path)
    assert store.first_missing("ingest") == 5 and store.first_missing("track") == 5
    assert store.status().frames_done == {"ingest": 5, "track": 5}
    for i in range(5):
        assert store.result(i).ob_in_cam[0, 3] == i and store.result(i).keyframe == (i % 2 == 0)
        assert store.rgb(i)[0, 0, 0] == i
    # Resuming continues at frame 5 and completes the run.
    for i in range(store.first_missing("track"), store.n_frames):
        store.write_result(i, FrameResult(np.eye(4)))
    assert store.status().complete("track")
