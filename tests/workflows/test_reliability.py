"""Run-folder reliability (issue 16): one run per folder, clean interrupts, resumable afterwards."""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gtr.errors import GtrError
from storage.store import RunStore
from workflows.runlock import LOCK_NAME, RunLock

GTR = str(Path(sys.executable).with_name("gtr"))
SHORT = ["synth.frames=16", "synth.width=320", "synth.height=240", "synth.turn_deg=60", "synth.tilt_deg=20",
         "progress=false", "recon=keyframe_tsdf", "recon.texture.size_px=256"]


def poses(out: Path) -> np.ndarray:
    return np.stack([np.loadtxt(p) for p in sorted((out / "ob_in_cam").glob("*.txt"))])


def test_a_second_lock_refuses_naming_the_holder_and_a_dead_holder_never_blocks(tmp_path):
    with RunLock(tmp_path):
        with pytest.raises(GtrError) as refused:
            with RunLock(tmp_path):
                pass
        message = str(refused.value)
        assert "another gtr run is using this run folder" in message and f"pid {os.getpid()}" in message
    # A lock file left by a process that died (kill -9) holds no flock: the next run takes it over.
    (tmp_path / LOCK_NAME).write_text(json.dumps({"host": "elsewhere", "pid": 999999}))
    with RunLock(tmp_path) as lock:
        assert f"pid {os.getpid()}" in lock.holder()


def test_two_runs_on_one_output_the_second_refuses_and_the_first_is_untouched(tmp_path):
    first, single = tmp_path / "run", tmp_path / "single"
    running = subprocess.Popen([GTR, "demo", f"output={first}", *SHORT], cwd=tmp_path, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not ((first / LOCK_NAME).is_file() and (first / LOCK_NAME).read_text()) and time.time() < deadline:
        time.sleep(0.2)
    second = subprocess.run([GTR, "demo", f"output={first}", *SHORT, "tracker=points"], cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    assert running.wait(timeout=600) == 0, running.stderr.read()[-2000:]
    assert second.returncode == 2, second.stderr[-2000:]
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1 and "another gtr run is using this run folder" in lines[0], second.stderr
    assert "Traceback" not in second.stderr
    assert "tracker=points" not in (first / ".hydra" / "overrides.yaml").read_text()  # the first run's record
    subprocess.run([GTR, "demo", f"output={single}", *SHORT], cwd=tmp_path, check=True, capture_output=True,
                   timeout=600)
    np.testing.assert_allclose(poses(first), poses(single), atol=1e-9)


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupt_stops_with_one_line_and_the_run_resumes(tmp_path, signum, code):
    out = tmp_path / "run"
    running = subprocess.Popen([GTR, "demo", f"output={out}", *SHORT], cwd=tmp_path, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "run.zarr").exists() and time.time() < deadline:  # ingest has begun: Ray is up
        time.sleep(0.2)
    time.sleep(1.0)
    running.send_signal(signum)
    stdout, stderr = running.communicate(timeout=120)
    assert running.returncode == code, stderr[-3000:]
    assert "Traceback" not in stderr and "Stack trace" not in stderr, stderr[-3000:]
    last = stderr.strip().splitlines()[-1]
    assert last.startswith(f"gtr: interrupted ({signal.Signals(signum).name}) during ") and "resume" in last, stderr
    if signum == signal.SIGINT:  # resuming after either is the same code path: checked once
        resumed = subprocess.run([GTR, "demo", f"output={out}", *SHORT], cwd=tmp_path, capture_output=True,
                                 text=True, timeout=600)
        assert resumed.returncode == 0, resumed.stderr[-3000:]
        assert len(poses(out)) == 16


def test_a_stop_signal_swallowed_on_its_way_up_still_ends_the_run_at_the_next_stage(monkeypatch):
    """CI once saw SIGTERM land where something swallowed the exception: the run finished with exit 0."""
    from workflows import pipeline, runlock

    monkeypatch.setattr(runlock, "received_signal", None)
    pipeline._stage("ingest")  # nothing arrived: no effect
    try:
        runlock._raise_interrupted(signal.SIGTERM, None)
    except BaseException:  # noqa: BLE001 - what a careless library does
        pass
    with pytest.raises(KeyboardInterrupt) as stopped:
        pipeline._stage("tracking")
    assert runlock.interruption(stopped.value).exit_code == 143 and pipeline.current_stage == "ingest"


def test_an_empty_input_is_one_error_line(tmp_path):
    """``input=`` left empty once checked the current directory."""
    proc = subprocess.run([GTR, "input=", f"output={tmp_path / 'run'}", "progress=false"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines()[-1] == "gtr: error: input: is empty: give a sequence folder, " \
                                                   "e.g. input=path/to/seq"


def test_an_output_folder_that_cannot_be_written_is_one_error_line(tmp_path):
    """A file in the way, a path the system refuses (as root a chmod'ed folder is still writable, so
    /proc stands in for a read-only place): one line naming ``output=``, exit 2, no Hydra traceback."""
    (tmp_path / "a_file").write_text("x")
    for output, reason in ((tmp_path / "a_file" / "run", "Not a directory"), ("/proc/gtr_run", "")):
        proc = subprocess.run([GTR, "input=demo", f"output={output}", "progress=false"], cwd=tmp_path,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
        line = proc.stderr.strip().splitlines()[-1]
        assert line.startswith(f"gtr: error: output={output}: cannot write the run folder there") and reason in line


def test_too_few_keyframes_is_one_error_line_and_no_empty_mesh(tmp_path):
    """A 2-frame sequence once ended in a traceback and a 'done' stage with an empty mesh.ply."""
    out = tmp_path / "run"
    args = [GTR, "demo", f"output={out}", "synth.frames=2", "synth.width=320", "synth.height=240",
            "recon=keyframe_tsdf", "progress=false"]
    for _ in range(2):  # the stage is not marked done: a rerun says the same
        proc = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=300)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
        assert lines[-1].startswith(f"gtr: error: {out / 'mesh.ply'}: the reconstructed mesh is empty"), lines
        assert not (out / "mesh.ply").exists() and len(poses(out)) == 2


def test_a_store_whose_creation_was_interrupted_is_recreated_and_lost_markers_are_redone(tmp_path, caplog):
    """A crash while run.zarr was created once made every later run and `gtr status` fail with
    KeyError: 'frame_ids'; deleting run.zarr/progress gave KeyError: 'progress'."""
    import shutil

    import zarr

    from storage.store import RunStore, StoreError

    path = tmp_path / "run.zarr"
    zarr.open_group(path, mode="w", zarr_format=3).attrs["schema_version"] = 1  # what a crash leaves
    with pytest.raises(StoreError, match="incomplete run store"):
        RunStore.open(path)
    ids, K = ["000000", "000001"], np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])
    store = RunStore.open_or_create(path, ids, 60, 80, K)
    assert store.frame_ids == ids and "recreating it" in caplog.text
    store.mark_frame_done("ingest", 0)
    shutil.rmtree(path / "progress")
    again = RunStore.open_or_create(path, ids, 60, 80, K)
    assert not again.frames_done("ingest").any() and "markers are missing" in caplog.text
    assert not (tmp_path / "run.zarr.creating").exists()


def test_lost_and_truncated_chunks_are_one_warning_each_and_the_frame_is_redone(tmp_path):
    """A deleted pose chunk with its marker set once made every rerun fail with 'tracking did not finish';
    a truncated chunk gave an 88–102-line zstd traceback naming no file."""
    out = tmp_path / "run"
    args = [GTR, "demo", f"output={out}", *SHORT]
    subprocess.run(args, cwd=tmp_path, check=True, capture_output=True, timeout=600)
    before = poses(out)
    (out / "run.zarr" / "results" / "ob_in_cam" / "c" / "9" / "0" / "0").unlink()
    for array, chunk in (("frames/rgb", "c/4/0/0/0"), ("results/mask", "c/7/0/0")):
        path = out / "run.zarr" / array / chunk
        path.write_bytes(path.read_bytes()[:20])
    again = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    log = again.stdout + again.stderr
    assert again.returncode == 0 and "Traceback" not in log, again.stderr[-3000:]
    assert "results/ob_in_cam: frame 000009 has no pose; re-tracking it" in log, log[-3000:]
    assert "frames/rgb: frame 000004 cannot be decoded" in log and "results/mask: frame 000007 cannot be decoded" in log
    np.testing.assert_allclose(poses(out), before, atol=1e-9)


def test_changed_settings_or_inputs_redo_the_stages_they_feed(tmp_path):
    """Re-running a finished run with other settings once kept the old poses (and mesh) while rewriting
    .hydra/; replaced input images with the same ids were not noticed."""
    import shutil

    import trimesh

    from storage.store import RunStore

    out, fresh = tmp_path / "run", tmp_path / "fresh"
    base = [GTR, "demo", *SHORT]
    subprocess.run([*base, f"output={out}"], cwd=tmp_path, check=True, capture_output=True, timeout=600)
    faces = len(trimesh.load(out / "mesh.ply", force="mesh").faces)

    points = subprocess.run([*base, f"output={out}", "tracker=points"], cwd=tmp_path, capture_output=True,
                            text=True, timeout=600)
    assert points.returncode == 0 and "tracking settings changed since the last run (mode)" in points.stdout + points.stderr, \
        points.stderr[-3000:]
    subprocess.run([*base, f"output={fresh}", "tracker=points"], cwd=tmp_path, check=True, capture_output=True,
                   timeout=600)
    np.testing.assert_allclose(poses(out), poses(fresh), atol=1e-9)

    coarse = subprocess.run([*base, f"output={out}", "tracker=points", "recon.voxel_m=0.004"], cwd=tmp_path,
                            capture_output=True, text=True, timeout=600)
    assert coarse.returncode == 0, coarse.stderr[-3000:]
    assert "reconstruction settings changed since the last run (voxel_m)" in coarse.stdout + coarse.stderr
    assert "tracking settings changed" not in coarse.stdout + coarse.stderr
    assert len(trimesh.load(out / "mesh.ply", force="mesh").faces) < 0.6 * faces

    shutil.copy(out / "input" / "rgb" / "000004.png", out / "input" / "rgb" / "000005.png")  # same id, new image
    replaced = subprocess.run([*base, f"output={out}", "tracker=points", "recon.voxel_m=0.004"], cwd=tmp_path,
                              capture_output=True, text=True, timeout=600)
    assert replaced.returncode == 0, replaced.stderr[-3000:]
    assert "1 input file(s) changed since the last run (first: rgb/000005.png)" in \
        replaced.stdout + replaced.stderr, replaced.stderr[-3000:]
    store = RunStore.open(out / "run.zarr", mode="r")
    np.testing.assert_array_equal(store.rgb(5), store.rgb(4))


def test_a_textured_gt_mesh_is_read_and_an_unreadable_one_is_one_warning(sequence_copy, tmp_path, caplog):
    """A GT mesh with texture coordinates once crashed evaluation (trimesh needed Pillow) after tracking and
    reconstruction had finished, and nothing after it was written."""
    import logging

    import trimesh
    from PIL import Image

    from gtr.geometry import canonical_first_pose, invert_pose
    from gtr.io.sequence import open_sequence
    from gtr.metrics.evaluation import evaluate_run, write_pose_folder

    seq = open_sequence(sequence_copy)
    gt = seq.gt_poses()
    obj_from_gt = invert_pose(canonical_first_pose(seq.depth_m(0), seq.K, seq.mask(0))) @ gt[0]
    run = tmp_path / "run"
    write_pose_folder(run / "ob_in_cam", seq.frame_ids, gt @ invert_pose(obj_from_gt))
    plain = trimesh.load(sequence_copy / "gt_mesh.ply", force="mesh")
    mesh = plain.copy()
    mesh.apply_transform(obj_from_gt)
    mesh.export(run / "mesh.ply")

    uv = np.random.default_rng(0).uniform(0, 1, (len(plain.vertices), 2))
    textured = trimesh.Trimesh(plain.vertices, plain.faces, process=False, visual=trimesh.visual.TextureVisuals(
        uv=uv, image=Image.fromarray(np.full((8, 8, 3), 200, np.uint8))))
    (sequence_copy / "gt_mesh.ply").unlink()
    textured.export(sequence_copy / "gt_mesh.obj")  # obj + mtl + png
    assert (sequence_copy / "material.mtl").is_file() or list(sequence_copy.glob("*.mtl"))
    metrics = evaluate_run(run, sequence_copy)
    assert metrics["R_err_deg"] < 1e-3 and metrics["CD_mm"] < 0.01

    (sequence_copy / "gt_mesh.obj").unlink()
    (sequence_copy / "gt_mesh.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n")
    with caplog.at_level(logging.WARNING, logger="gtr"):
        metrics = evaluate_run(run, sequence_copy)
    assert metrics["R_err_deg"] < 1e-3 and "CD_mm" not in metrics  # pose metrics from frame 0's depth
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and "cannot read the GT mesh" in warnings[0] and "gt_mesh.ply" in warnings[0], warnings
    assert json.loads((run / "metrics.json").read_text())["R_err_deg"] == metrics["R_err_deg"]


def _blank(seq_dir: Path, frames: range, keep_masks: bool) -> None:
    """The object out of view in ``frames``: black colour, no depth, and an empty mask file (or none)."""
    import cv2

    for i in frames:
        name = f"{i:06d}.png"
        shape = cv2.imread(str(seq_dir / "depth" / name), cv2.IMREAD_UNCHANGED).shape
        cv2.imwrite(str(seq_dir / "rgb" / name), np.zeros((*shape, 3), np.uint8))
        cv2.imwrite(str(seq_dir / "depth" / name), np.zeros(shape, np.uint16))
        if keep_masks:
            cv2.imwrite(str(seq_dir / "masks" / name), np.zeros(shape, np.uint8))
        else:
            (seq_dir / "masks" / name).unlink()


@pytest.mark.parametrize("obj, keep_masks", [("box", True), ("drill", False)])
def test_an_object_out_of_view_is_absent_then_reacquired(tmp_path, obj, keep_masks):
    """Frames 10–15 blank once drifted the translation ~18 mm per frame and left it 134–171 mm off after
    the object came back, with exit 0 and no warning. Now they are flagged absent with the pose held, and
    the object is found again from the keyframes (SIFT for the textured box, ICP hypotheses for the drill)
    although it turned ~25° unseen."""
    import trimesh

    from gtr.io.sequence import open_sequence
    from gtr.metrics.pose import evaluate_poses
    from gtr.results import FLAG_ABSENT
    from gtr.synth.generate import SynthSpec, generate_sequence
    from gtr.synth.trajectory import TurntableTrajectory
    from gtr.tracking.tracker import OnlineTracker, TrackerConfig

    spec = SynthSpec(object=obj, frames=30, width=320, height=240,
                     trajectory=TurntableTrajectory(turn_deg=80.0, tilt_deg=20.0))
    seq_dir = generate_sequence(spec, tmp_path / "seq", progress=False)
    _blank(seq_dir, range(10, 16), keep_masks)
    seq = open_sequence(seq_dir)
    tracker = OnlineTracker(seq.K, TrackerConfig())
    results = [tracker.step(seq.rgb(i), seq.depth_m(i), seq.mask(i)) for i in range(len(seq))]
    absent = [i for i, r in enumerate(results) if r.flags & FLAG_ABSENT]
    assert absent == list(range(10, 16)), absent
    for i in absent:
        np.testing.assert_array_equal(results[i].ob_in_cam, results[9].ob_in_cam)
    vertices = np.asarray(trimesh.load(seq.gt_mesh_path, force="mesh").vertices)
    errors = evaluate_poses(np.stack([r.ob_in_cam for r in results]), seq.gt_poses(), vertices).per_frame
    assert errors["T_err_mm"][15] > 20.0  # held while the object moved on unseen
    # Back within 5 mm by frame 20 (measured 0.1–0.3 mm from frame 16 on). Frames after 22, where the turn
    # ends and the tilt begins, are left out: the drill loses ~3° there with or without the absence.
    returned = slice(16, 23)
    assert max(errors["T_err_mm"][returned]) < 5.0 and max(errors["R_err_deg"][returned]) < 2.0, errors


def test_a_run_stopped_while_the_object_is_out_of_view_resumes_identically(tmp_path):
    from gtr.synth.generate import SynthSpec, generate_sequence
    from gtr.synth.trajectory import TurntableTrajectory
    from gtr.tracking.tracker import TrackerConfig
    from resume_helpers import track_then_resume
    from storage.store import RunStore
    from workflows.ingest import ingest_sequence
    from workflows.track import TrackingActor

    spec = SynthSpec(object="box", frames=24, width=320, height=240,
                     trajectory=TurntableTrajectory(turn_deg=80.0, tilt_deg=20.0))
    seq_dir = generate_sequence(spec, tmp_path / "seq", progress=False)
    _blank(seq_dir, range(8, 12), keep_masks=True)
    config = dataclasses.asdict(TrackerConfig())
    reference = tmp_path / "reference.zarr"
    ingest_sequence(str(seq_dir), str(reference), progress=False)
    TrackingActor(str(reference), config).run(progress=False)
    for stop in (10, 14):  # inside the absence, and just after the object came back
        summary, poses = track_then_resume(seq_dir, config, stop, tmp_path / f"partial{stop}.zarr")
        assert summary["resumed_at"] == stop
        np.testing.assert_allclose(poses, RunStore.open(reference).poses(), atol=1e-6)


FAILING_WRITES = '''
"""Test-only fault injection, loaded by every Python process of the run (Ray's workers included)."""
import errno
import os

if os.environ.get("GTR_TEST_FAIL"):
    import storage.store as _store

    _method, _index, _code = os.environ["GTR_TEST_FAIL"].split(":")
    _original = getattr(_store.RunStore, _method)

    def _failing(self, index, *args, **kwargs):
        if index == int(_index):
            code = getattr(errno, _code)
            raise OSError(code, os.strerror(code), str(self.path / "results"))
        return _original(self, index, *args, **kwargs)

    setattr(_store.RunStore, _method, _failing)
'''


@pytest.fixture(scope="module")
def single_run_poses(tmp_path_factory) -> np.ndarray:
    out = tmp_path_factory.mktemp("single") / "run"
    subprocess.run([GTR, "demo", f"output={out}", *SHORT], cwd=out.parent, check=True, capture_output=True,
                   timeout=600)
    return poses(out)


@pytest.mark.parametrize("method, index, code, inline", [("write_result", 6, "EROFS", False),
                                                          ("write_frame", 9, "ENOSPC", True)])
def test_a_folder_that_turns_read_only_or_full_mid_run_is_one_line_and_resumes(tmp_path, single_run_poses, method,
                                                                                 index, code, inline):
    """A run folder that turned read-only (or a disk that filled up) during tracking or ingest once ended
    in an 85-line zarr traceback, exit 1. Measured outside the tests with a real full disk (a 2.5 MB
    tmpfs): the same line, and the resumed run's poses equal a single run's."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(FAILING_WRITES)
    out = tmp_path / "run"
    args = [GTR, "demo", f"output={out}", *SHORT, *(["ray.inline=true"] if inline else [])]
    env = {**os.environ, "PYTHONPATH": f"{hook}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "GTR_TEST_FAIL": f"{method}:{index}:{code}"}
    failed = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=600, env=env)
    stage = "tracking" if method == "write_result" else "ingest"
    assert failed.returncode == 2 and "Traceback" not in failed.stderr, failed.stderr[-3000:]
    errors = [line for line in failed.stderr.splitlines() if line.startswith("gtr: error:")]
    assert errors == [f"gtr: error: {out / 'run.zarr' / 'results'}: {os.strerror(getattr(errno, code))} "
                      f"during {stage}; everything stored before it is kept: free space or make the folder "
                      "writable, then run the same command to resume"], failed.stderr[-3000:]
    store = RunStore.open(out / "run.zarr", mode="r")
    done = store.frames_done("track" if stage == "tracking" else "ingest")
    assert done[:index].all() and not done[index:].any()  # what was written before the failure is kept
    resumed = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    np.testing.assert_allclose(poses(out), single_run_poses, atol=1e-9)
