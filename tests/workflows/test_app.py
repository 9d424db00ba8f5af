"""End-to-end: the Hydra app through embedded Ray, resuming, sweeps, and the plain subcommands."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import trimesh
import yaml

from gtr.geometry import canonical_first_pose, invert_pose
from gtr.io.sequence import open_sequence
from gtr.metrics.evaluation import evaluate_run, write_pose_folder
from storage.store import RunStore
from workflows.ingest import ingest_sequence

GTR = str(Path(sys.executable).with_name("gtr"))
TINY = ["synth.frames=5", "synth.width=160", "synth.height=120", "progress=false", "recon.texture.size_px=256"]
SHORT = ["synth.frames=16", "synth.width=320", "synth.height=240", "synth.turn_deg=60", "synth.tilt_deg=20",
         "progress=false", "recon.texture.size_px=256"]


def run_gtr(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    proc = subprocess.run([GTR, *args], capture_output=True, text=True, timeout=300, cwd=cwd)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_demo_run_tracks_through_ray_and_resumes(tmp_path):
    """End to end through embedded Ray on a short low-resolution sequence, with an accuracy bound."""
    out = tmp_path / "run"
    run_gtr("demo", f"output={out}", *SHORT, cwd=tmp_path)
    config = yaml.safe_load((out / ".hydra" / "config.yaml").read_text())
    assert config["input"] == "demo" and config["tracker"]["mode"] == "auto"
    store = RunStore.open(out / "run.zarr", mode="r")
    assert store.status().complete("ingest") and store.status().complete("track")
    seq = open_sequence(out / "input")
    np.testing.assert_array_equal(store.rgb(4), seq.rgb(4))
    np.testing.assert_allclose(store.gt_poses(), seq.gt_poses())
    assert len(list((out / "ob_in_cam").glob("*.txt"))) == 16
    keyframes = (out / "keyframes.txt").read_text().split()
    assert keyframes[0] == "000000" and 2 <= len(keyframes) <= 16
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["R_err_deg"] < 1.5 and metrics["T_err_mm"] < 5.0, metrics
    # A 60° turn sees part of the box: what is reconstructed must lie on it (precision), not cover it.
    assert metrics["precision"] > 0.95 and np.isfinite(metrics["CD_mm"]), metrics
    timings = json.loads((out / "timings.json").read_text())
    assert {"input_s", "validate_s", "ingest_s", "track_s", "recon_s", "total_s"} <= set(timings["stages_s"])
    assert (out / "report.png").is_file() and (out / "trajectory.png").is_file()
    textured = trimesh.load(out / "textured_mesh.obj", force="mesh")  # + .mtl + .png, baked from the keyframes
    assert isinstance(textured.visual, trimesh.visual.TextureVisuals) and len(textured.faces) > 0
    assert textured.visual.material.image.size == (256, 256) and "texture_s" in timings["stages_s"]
    assert {"features", "match", "solve", "total"} <= set(timings["tracker_median_ms"])
    table = (out / "frames.csv").read_text().splitlines()
    header = table[0].split(",")
    assert len(table) == 17 and header[:4] == ["frame", "keyframe", "confidence", "low_texture"]
    assert "lost" in header and "geometry_overruled" in header
    confidence = [float(row.split(",")[2]) for row in table[1:]]
    assert confidence[0] == 1.0 and np.median(confidence) > 0.8, confidence
    tum = np.loadtxt(out / "trajectory_tum.txt")  # evo's TUM format: t tx ty tz qx qy qz qw
    assert tum.shape == (16, 8) and np.allclose(np.diff(tum[:, 0]), 1 / 30)
    np.testing.assert_allclose(tum[5, 1:4], np.loadtxt(out / "ob_in_cam" / "000005.txt")[:3, 3], atol=1e-8)
    np.testing.assert_allclose(np.loadtxt(out / "gt_tum.txt")[:, 1:4], store.gt_poses()[:, :3, 3], atol=1e-8)
    before = (out / "timings.json").read_bytes()
    again = run_gtr("demo", f"output={out}", *SHORT, cwd=tmp_path)
    log = again.stderr + again.stdout
    assert "demo input already generated" in log and "ingest: 0 frames written" in log
    assert "tracked 0 frames" in log
    assert "nothing to redo" in log and (out / "timings.json").read_bytes() == before  # the working run's


def test_gaussian_route_resumes_without_redoing_finished_stages(tmp_path):
    out = tmp_path / "run"
    small = ["recon=gs_tsdf", "recon.gaussians.fit_iterations=20", "recon.gaussians.subdivisions=1",
             "recon.gaussians.view_px=96", "recon.voxel_m=0.003"]
    first = run_gtr("demo", f"output={out}", *SHORT, *small, cwd=tmp_path)
    log = first.stderr + first.stdout
    assert "gs_fit:" in log and "gs_views: views " in log
    for name in ("mesh.ply", "gaussians.ply", "report.png", "trajectory.png", "metrics.json", "timings.json"):
        assert (out / name).is_file(), name
    fitted = (out / "gaussians.ply").stat().st_mtime_ns
    # A run killed while fusing: the mesh and its stage marker are missing, the earlier stages are done.
    store = RunStore.open(out / "run.zarr")
    stages = dict(store.group.attrs["stages"])
    stages.pop("recon")
    store.group.attrs["stages"] = stages
    (out / "mesh.ply").unlink()
    again = run_gtr("demo", f"output={out}", *SHORT, *small, cwd=tmp_path)
    log = again.stderr + again.stdout
    assert "gs_fit:" not in log and "gs_views:" not in log and "recon: vertices" in log
    assert (out / "gaussians.ply").stat().st_mtime_ns == fitted and (out / "mesh.ply").is_file()
    timings = json.loads((out / "timings.json").read_text())["stages_s"]
    assert "recon_s" in timings and "report_s" in timings
    # The markers say done, the data says otherwise: a truncated gaussians.ply is fitted again (and the
    # views and mesh built from it redone), a lost views chunk is rendered again.
    ply = (out / "gaussians.ply").read_bytes()
    (out / "gaussians.ply").write_bytes(ply[: len(ply) // 2])
    healed = run_gtr("demo", f"output={out}", *SHORT, *small, cwd=tmp_path)
    log = healed.stderr + healed.stdout
    assert "gs_fit: " in log and "cannot be read" in log and "running it again" in log
    assert "gs_views: views" in log and "recon: vertices" in log
    assert (out / "gaussians.ply").read_bytes() == ply  # the same fit, byte for byte
    chunk = next(p for p in sorted((out / "run.zarr" / "views" / "rgb").rglob("*")) if p.is_file())
    chunk.write_bytes(chunk.read_bytes()[:10])
    healed = run_gtr("demo", f"output={out}", *SHORT, *small, cwd=tmp_path)
    log = healed.stderr + healed.stdout
    assert "gs_fit:" not in log  # the Gaussians were fine: not fitted again
    assert "gs_views: the stored views cannot be read" in log and "gs_views: views" in log
    # Data that decodes but is not what the stage wrote: a lost views chunk (zarr reads it back as zeros)
    # and a mesh.ply replaced by another file.
    mesh = (out / "mesh.ply").read_bytes()
    next(p for p in sorted((out / "run.zarr" / "views" / "depth").rglob("*")) if p.is_file()).unlink()
    healed = run_gtr("demo", f"output={out}", *SHORT, *small, cwd=tmp_path)
    log = healed.stderr + healed.stdout
    assert "gs_fit:" not in log and "holds other data than was written" in log and "gs_views: views" in log, log
    assert (out / "mesh.ply").read_bytes() == mesh
    (out / "mesh.ply").write_bytes((out / "input" / "gt_mesh.ply").read_bytes())
    healed = run_gtr("demo", f"output={out}", *SHORT, *small, cwd=tmp_path)
    log = healed.stderr + healed.stdout
    assert "recon: " in log and "is not the file this stage wrote" in log and "gs_views:" not in log
    assert (out / "mesh.ply").read_bytes() == mesh


def test_multirun_sweep(tmp_path):
    # The sweep names the default mesh route explicitly (the 3DGS route has its own test above).
    run_gtr("-m", "input=demo", "synth.object=can,dino", "recon=keyframe_tsdf", *TINY,
            f"hydra.sweep.dir={tmp_path / 'sweep'}", cwd=tmp_path)
    for job, name in ((0, "can"), (1, "dino")):
        info = json.loads((tmp_path / "sweep" / str(job) / "input" / "synth.json").read_text())
        assert info["spec"]["object"] == name
        assert RunStore.open(tmp_path / "sweep" / str(job) / "run.zarr", mode="r").status().complete("ingest")
        assert (tmp_path / "sweep" / str(job) / "mesh.ply").is_file()
        assert not (tmp_path / "sweep" / str(job) / "gaussians.ply").exists()


def test_ingest_resumes_a_partial_store(small_sequence, tmp_path):
    seq = open_sequence(small_sequence)
    store = RunStore.create(tmp_path / "run.zarr", seq.frame_ids, seq.height, seq.width, seq.K)
    for i in range(3):
        store.write_frame(i, seq.rgb(i), seq.depth_mm(i), seq.mask(i))
    result = ingest_sequence(str(small_sequence), str(tmp_path / "run.zarr"), progress=False)
    assert result["written"] == 3
    np.testing.assert_array_equal(RunStore.open(tmp_path / "run.zarr").rgb(5), seq.rgb(5))


def test_eval_of_gt_in_the_tracker_frame_scores_zero(small_sequence, tmp_path):
    """A perfect run, expressed in gtr's own object frame (frame-0 centroid), scores zero error."""
    seq = open_sequence(small_sequence)
    gt = seq.gt_poses()
    first = canonical_first_pose(seq.depth_m(0), seq.K, seq.mask(0))
    obj_from_gt = invert_pose(first) @ gt[0]  # maps GT-object-frame points into gtr's object frame
    pred = gt @ invert_pose(obj_from_gt)
    run = tmp_path / "run"
    write_pose_folder(run / "ob_in_cam", seq.frame_ids, pred)
    mesh = trimesh.load(seq.gt_mesh_path, force="mesh")
    mesh.apply_transform(obj_from_gt)
    mesh.export(run / "mesh.ply")
    metrics = evaluate_run(run, small_sequence)
    assert metrics["R_err_deg"] < 1e-3 and metrics["T_err_mm"] < 1e-3
    assert metrics["ADD_auc"] > 99.9 and metrics["CD_mm"] < 0.01 and metrics["F_score"] == 1.0
    assert json.loads((run / "metrics.json").read_text())["CD_mm"] == metrics["CD_mm"]


def test_version_and_help_list_every_subcommand(tmp_path):
    from gtr import __version__

    assert run_gtr("--version", cwd=tmp_path).stdout.strip() == f"gtr {__version__}"
    lines = run_gtr("--help", cwd=tmp_path).stdout.splitlines()
    for command in ("input=SEQ output=OUT", "demo", "synth", "eval", "convert kinect", "status", "bench", "--version",
                    "input=SEQ --help"):
        assert sum(line.strip().startswith(f"gtr {command}") for line in lines) == 1, command


def test_synth_eval_status_subcommands(tmp_path):
    run_gtr("synth", "--object", "bottle", "--frames", "3", "--width", "160", "--height", "120",
            "--out", str(tmp_path / "seq"), cwd=tmp_path)
    assert len(open_sequence(tmp_path / "seq")) == 3
    bad = subprocess.run([GTR, "eval", str(tmp_path / "missing"), str(tmp_path / "seq")], capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and "missing folder of predicted poses" in bad.stderr and "Traceback" not in bad.stderr
    store = RunStore.create(tmp_path / "r" / "run.zarr", ["0", "1"], 4, 4, np.eye(3))
    store.write_frame(0, np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint16), None)
    store.set_fingerprint("track", {"mode": "auto", "spin": {"enabled": True}})
    store.mark_stage_done("spin_graph", {"keyframes_moved": 3})
    status = run_gtr("status", str(tmp_path / "r"), cwd=tmp_path)
    assert "ingest 1/2 frames" in status.stdout
    assert "track" in status.stdout and "2 settings" in status.stdout and "keyframes_moved=3" in status.stdout
    full = run_gtr("status", str(tmp_path / "r"), "--settings", cwd=tmp_path)
    assert '"mode": "auto"' in full.stdout


def test_first_mask_only_run_writes_object_and_occluder_masks(tmp_path):
    """A hand sweeps in front of the box and only frame 0's mask is used: the propagated masks keep the
    hand out, and the run folder shows both (PNGs and the report's mask row)."""
    import cv2

    out = tmp_path / "run"
    run_gtr("demo", f"output={out}", *SHORT, "synth.variety=random", "synth.seed=1000", "synth.occluder=hand",
            "tracker.first_mask_only=true", cwd=tmp_path)
    used = sorted((out / "masks_used").glob("*.png"))
    assert len(used) == 16 and len(list((out / "masks_occluder").glob("*.png"))) == 16
    frames = open_sequence(out / "input")
    overlap, hand_seen, ious = 0, 0, []
    for i, path in enumerate(used):
        mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) > 0
        occluder = cv2.imread(str(out / "masks_occluder" / path.name), cv2.IMREAD_GRAYSCALE) > 0
        hand, truth = frames.occluder(i), frames.mask(i)
        overlap += np.count_nonzero(mask & hand)
        hand_seen += np.count_nonzero(occluder & hand)
        ious.append(np.count_nonzero(mask & truth) / np.count_nonzero(mask | truth))
    assert overlap == 0 and hand_seen > 1000 and np.median(ious) > 0.95, (overlap, hand_seen, np.median(ious))
    table = (out / "frames.csv").read_text().splitlines()
    assert all(row.split(",")[table[0].split(",").index("mask_propagated")] == "1" for row in table[2:])
    metrics = json.loads((out / "metrics.json").read_text())
    # Per-frame masks on the same frames: 2.55°, precision 0.935 (a hard 60° turn behind the hand at 320x240).
    assert metrics["R_err_deg"] < 3.2 and metrics["precision"] > 0.9, metrics
    report = cv2.imread(str(out / "report.png"))
    assert report.shape[0] == 3 * 256  # 3DGS row, mesh row, mask row


def test_a_run_started_from_a_box_prompt_tracks_as_the_one_from_the_first_mask(tmp_path):
    """No masks/ at all, frame 0's mask from ``first_mask=box:...``: the mask and its overlay land in the run
    folder, the run tracks within 0.2° of the run given the true first mask (both propagate the rest), a
    rerun resumes, and a box on nothing is one line naming frame 0's image, exit 2."""
    import cv2
    import shutil

    from gtr.synth.generate import SynthSpec, generate_sequence
    from gtr.synth.trajectory import TurntableTrajectory

    spec = SynthSpec(object="box", frames=16, width=320, height=240, variety="random", seed=1001,
                     trajectory=TurntableTrajectory(turn_deg=60.0, tilt_deg=20.0))
    full = generate_sequence(spec, tmp_path / "full", progress=False)
    truth = open_sequence(full).mask(0)
    given, bare = Path(shutil.copytree(full, tmp_path / "given")), Path(shutil.copytree(full, tmp_path / "bare"))
    for path in sorted((given / "masks").glob("*.png"))[1:]:
        path.unlink()  # the true first mask only
    shutil.rmtree(bare / "masks")
    ys, xs = np.nonzero(truth)
    box = f"[{xs.min() - 12},{ys.min() - 12},{xs.max() + 13},{ys.max() + 13}]"  # Hydra's list: a box
    common = ["recon=keyframe_tsdf", "progress=false"]
    run_gtr(f"input={given}", f"output={tmp_path / 'run_given'}", *common, cwd=tmp_path)
    out = tmp_path / "run_box"
    run_gtr(f"input={bare}", f"output={out}", f"first_mask={box}", *common, cwd=tmp_path)
    mask = cv2.imread(str(out / "first_mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    assert np.count_nonzero(mask & truth) / np.count_nonzero(mask | truth) >= 0.9
    assert cv2.imread(str(out / "first_mask_overlay.png")).shape == (240, 320, 3)
    from_box = json.loads((out / "metrics.json").read_text())
    from_mask = json.loads((tmp_path / "run_given" / "metrics.json").read_text())
    assert from_mask["R_err_deg"] < 2.0, from_mask
    assert abs(from_box["R_err_deg"] - from_mask["R_err_deg"]) <= 0.2, (from_box, from_mask)
    again = run_gtr(f"input={bare}", f"output={out}", f"first_mask={box}", *common, cwd=tmp_path)
    assert "ingest: 0 frames written" in again.stderr + again.stdout
    empty = subprocess.run([GTR, f"input={bare}", f"output={tmp_path / 'run_empty'}", "first_mask='box:0,0,20,20'",
                            *common], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    lines = [line for line in empty.stderr.splitlines() if line.startswith("gtr: error")]
    assert empty.returncode == 2 and len(lines) == 1, empty.stderr[-2000:]
    assert "rgb/000000.png" in lines[0] and "first_mask=box:0,0,20,20" in lines[0], lines
    missing = subprocess.run([GTR, f"input={bare}", f"output={tmp_path / 'run_none'}", *common],
                             capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert missing.returncode == 2 and "masks: missing folder" in missing.stderr, missing.stderr[-2000:]
