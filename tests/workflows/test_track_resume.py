"""A tracking run killed mid-sequence resumes from the store and ends with the same poses."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np

from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.synth.trajectory import TurntableTrajectory
from gtr.results import FLAG_LOST
from gtr.pgo.loop import PGOConfig
from gtr.tracking.tracker import TrackerConfig
from storage.store import RunStore
from workflows.ingest import ingest_sequence
from workflows.track import TrackingActor

from resume_helpers import track_then_resume

CHILD = textwrap.dedent("""
    import sys, dataclasses
    from workflows.track import TrackingActor
    from gtr.tracking.tracker import TrackerConfig
    TrackingActor(sys.argv[1], dataclasses.asdict(TrackerConfig())).run(progress=False)
""")


def _tracked_reference(tmp_path, obj: str, frames: int, turn_deg: float):
    """(sequence folder, tracker config dict, store tracked in one go) of a short synthetic turn."""
    spec = SynthSpec(object=obj, frames=frames, width=320, height=240,
                     trajectory=TurntableTrajectory(turn_deg=turn_deg, tilt_deg=20.0))
    seq_dir = generate_sequence(spec, tmp_path / "seq", progress=False)
    config = dataclasses.asdict(TrackerConfig())
    reference = tmp_path / "reference.zarr"
    ingest_sequence(str(seq_dir), str(reference), progress=False)
    TrackingActor(str(reference), config).run(progress=False)
    return seq_dir, config, reference


def test_killed_tracking_resumes_to_identical_poses(tmp_path):
    seq_dir, config, reference = _tracked_reference(tmp_path, "drill", 14, turn_deg=50.0)

    killed = tmp_path / "killed.zarr"
    ingest_sequence(str(seq_dir), str(killed), progress=False)
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(killed)],
                             env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    deadline = time.time() + 120
    store = RunStore.open(killed, mode="r")
    while time.time() < deadline and store.status().frames_done["track"] < 7:
        time.sleep(0.05)
    os.kill(child.pid, signal.SIGKILL)
    child.wait(timeout=10)
    done = RunStore.open(killed).status().frames_done["track"]
    assert 7 <= done < 14, done
    summary = TrackingActor(str(killed), config).run(progress=False)
    assert summary["resumed_at"] == done and summary["tracked"] == 14 - done
    np.testing.assert_allclose(RunStore.open(killed).poses(), RunStore.open(reference).poses(), atol=1e-6)
    np.testing.assert_array_equal(RunStore.open(killed).keyframes(), RunStore.open(reference).keyframes())


def test_resume_inside_a_lost_streak_coasts_on_the_same_velocity(tmp_path):
    """Stopped while the can's print is out of view (every frame lost), the resumed run re-derives the
    coasting velocity from the poses before the streak and continues as if never stopped."""
    seq_dir, config, reference = _tracked_reference(tmp_path, "can", 40, turn_deg=240.0)
    flags = [RunStore.open(reference, mode="r").result(i).flags for i in range(40)]
    lost = [i for i, f in enumerate(flags) if f & FLAG_LOST]
    stop = lost[len(lost) // 2]
    assert stop - 3 in lost and stop - 1 in lost, lost  # inside a streak

    summary, poses = track_then_resume(seq_dir, config, stop, tmp_path / "partial.zarr")
    assert summary["resumed_at"] == stop
    np.testing.assert_allclose(poses, RunStore.open(reference).poses(), atol=1e-6)


def _tracked_with_a_mesh(tmp_path, spec: SynthSpec):
    """``spec`` generated, ingested and tracked with the defaults but the offline passes off (``spin=off``),
    and a mesh marked built from those poses; returns (store path, the tracked poses)."""
    from gtr.pgo.spin import SpinGraphConfig

    seq_dir = generate_sequence(spec, tmp_path / "seq", progress=False)
    store_path = tmp_path / "run.zarr"
    ingest_sequence(str(seq_dir), str(store_path), progress=False)
    TrackingActor(str(store_path), dataclasses.asdict(TrackerConfig(spin=SpinGraphConfig(enabled=False)))
                  ).run(progress=False)
    RunStore.open(store_path).mark_stage_done("recon", {"vertices": 1})
    return store_path, RunStore.open(store_path).poses()


def test_offline_loop_closure_rewrites_the_poses_once_and_forgets_the_stale_mesh(tmp_path):
    spec = SynthSpec(object="box", frames=32, width=320, height=240,
                     trajectory=TurntableTrajectory(turn_deg=360.0, tilt_deg=0.0))
    store_path, chain = _tracked_with_a_mesh(tmp_path, spec)

    offline = dataclasses.asdict(TrackerConfig(pgo=PGOConfig(offline=True)))
    summary = TrackingActor(str(store_path), offline).run(progress=False)
    store = RunStore.open(store_path)
    assert summary["tracked"] == 0 and summary["offline_pgo"]["closures"] == 1
    assert summary["offline_pgo"]["keyframes_moved"] > 0
    assert store.stage_done("pgo_offline") and not store.stage_done("recon")
    corrected = store.poses()
    assert np.abs(corrected - chain).max() > 1e-6
    np.testing.assert_allclose(corrected[0], chain[0], atol=1e-12)          # the first keyframe is the gauge

    again = TrackingActor(str(store_path), offline).run(progress=False)      # done once: not replayed
    assert again["offline_pgo"] is None
    np.testing.assert_array_equal(RunStore.open(store_path).poses(), corrected)


def test_the_spin_graph_rewrites_the_poses_once_and_forgets_the_stale_mesh(tmp_path):
    from gtr.geometry import geodesic_deg, invert_pose
    from gtr.pgo.spin import SpinGraphConfig

    # A randomised can (dev seed 1000) turning 6° per frame: the online tracker loses most of the turn.
    spec = SynthSpec(object="can", frames=60, seed=1000, variety="random",
                     trajectory=TurntableTrajectory(turn_fraction=1.0))
    store_path, tracked = _tracked_with_a_mesh(tmp_path, spec)

    spin = dataclasses.asdict(TrackerConfig(spin=SpinGraphConfig(enabled=True)))
    summary = TrackingActor(str(store_path), spin).run(progress=False)
    store = RunStore.open(store_path)
    assert summary["tracked"] == 0 and summary["spin_graph"]["keyframes_moved"] > 0
    assert store.stage_done("spin_graph") and not store.stage_done("recon")
    corrected = store.poses()
    np.testing.assert_allclose(corrected[0], tracked[0], atol=1e-12)        # the first keyframe is the gauge
    gt = store.gt_poses()

    def mean_error(poses):
        return np.mean([geodesic_deg((p @ invert_pose(poses[0]))[:3, :3], (g @ invert_pose(gt[0]))[:3, :3])
                        for p, g in zip(poses, gt)])

    assert mean_error(tracked) > 30.0 and mean_error(corrected) < 2.0, (mean_error(tracked), mean_error(corrected))
    again = TrackingActor(str(store_path), spin).run(progress=False)         # done once: not run again
    assert again["spin_graph"] is None
    np.testing.assert_array_equal(RunStore.open(store_path).poses(), corrected)


def test_a_sparse_print_can_stops_its_coast_at_the_tilt_and_resumes_identically(tmp_path):
    """A can with a few sparse marks (randomised development seed 1005, 640x480) turning 4° per frame,
    then tilting: the coasting of its lost frames stops when the tilt begins (frame 63), and a run stopped
    inside the stopped coast resumes to the same poses. (Until session 18 this test ran seed 1000 and also
    held that the spin scan on print images keeps more of the turn than plain images — 29.9° against
    46.8°. With the generator's shading fixed in session 19, renderer version 2, seed 1000 measures 85.1°
    against 35.3° and stops no coast: the contrast reversed, and the bench, not this test, now carries that
    comparison — README Results.)"""
    from gtr.io.sequence import open_sequence
    from gtr.results import FLAG_COAST_STOPPED

    spec = SynthSpec(object="can", frames=80, seed=1005, variety="random",
                     trajectory=TurntableTrajectory(turn_deg=240.0, tilt_deg=60.0))
    seq_dir = generate_sequence(spec, tmp_path / "seq", progress=False)
    config = dataclasses.asdict(TrackerConfig())
    reference = tmp_path / "reference.zarr"
    ingest_sequence(str(seq_dir), str(reference), progress=False)
    TrackingActor(str(reference), config).run(progress=False)
    store = RunStore.open(reference, mode="r")
    seq = open_sequence(seq_dir)

    stopped = [i for i in range(len(seq)) if store.result(i).flags & FLAG_COAST_STOPPED]
    assert stopped, "the tilt did not stop the coasting"
    stop = stopped[0] + 1
    summary, poses = track_then_resume(seq_dir, config, stop, tmp_path / "partial.zarr")
    assert summary["resumed_at"] == stop
    np.testing.assert_allclose(poses, store.poses(), atol=1e-6)
