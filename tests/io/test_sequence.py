"""Sequence reader: smoke, round-trip, and one test per user mistake (exception vocabulary)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from gtr.errors import SequenceError
from gtr.io.sequence import open_sequence

FIRST = "000000"


def problems_of(path: Path) -> list[str]:
    with pytest.raises(SequenceError) as info:
        open_sequence(path)
    return [str(p) for p in info.value.problems]


def only_problem(path: Path) -> str:
    found = problems_of(path)
    assert len(found) == 1, found
    return found[0]


def test_smoke_reads_valid_sequence(small_sequence):
    seq = open_sequence(small_sequence)
    assert len(seq) == 6 and seq.frame_ids[0] == FIRST
    assert (seq.height, seq.width) == (240, 320)
    assert seq.rgb(0).shape == (240, 320, 3) and seq.rgb(0).dtype == np.uint8
    depth = seq.depth_m(0)
    assert depth.dtype == np.float32 and 0.3 < np.median(depth[seq.mask(0)]) < 0.7
    assert seq.has_gt_poses and seq.gt_poses().shape == (6, 4, 4)
    assert seq.gt_mesh_path is not None and not seq.warnings


def test_missing_sequence_folder(tmp_path):
    assert only_problem(tmp_path / "nope").endswith("sequence folder does not exist")


def test_missing_depth_folder(sequence_copy):
    import shutil

    shutil.rmtree(sequence_copy / "depth")
    assert only_problem(sequence_copy) == f"{sequence_copy / 'depth'}: missing folder"


def test_unreadable_png(sequence_copy):
    (sequence_copy / "rgb" / "000002.png").write_bytes(b"this is not an image")
    msg = only_problem(sequence_copy)
    assert msg.startswith(str(sequence_copy / "rgb" / "000002.png")) and "cannot be decoded" in msg


def test_truncated_png(sequence_copy):
    path = sequence_copy / "depth" / "000003.png"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    msg = only_problem(sequence_copy)
    assert msg.startswith(str(path)) and "truncated PNG" in msg


def test_depth_not_16_bit(sequence_copy):
    path = sequence_copy / "depth" / "000001.png"
    cv2.imwrite(str(path), np.full((240, 320), 100, np.uint8))
    msg = only_problem(sequence_copy)
    assert msg.startswith(str(path)) and "16-bit" in msg and "uint8" in msg


def test_rgb_depth_size_mismatch(sequence_copy):
    path = sequence_copy / "depth" / "000004.png"
    cv2.imwrite(str(path), np.full((120, 160), 500, np.uint16))
    msg = only_problem(sequence_copy)
    assert msg.startswith(str(path)) and "160x120" in msg and "320x240" in msg


def test_rgb_without_depth(sequence_copy):
    (sequence_copy / "depth" / "000005.png").unlink()
    msg = only_problem(sequence_copy)
    assert msg.startswith(str(sequence_copy / "rgb" / "000005.png")) and "no depth image" in msg


def test_intrinsics_not_3x3(sequence_copy):
    (sequence_copy / "cam_K.txt").write_text("600 0 320\n0 600 240\n")
    msg = only_problem(sequence_copy)
    assert msg.startswith(str(sequence_copy / "cam_K.txt")) and "must be 3x3" in msg and "got 6" in msg


def test_intrinsics_not_finite(sequence_copy):
    (sequence_copy / "cam_K.txt").write_text("600 0 320\n0 nan 240\n0 0 1\n")
    msg = only_problem(sequence_copy)
    assert msg.startswith(str(sequence_copy / "cam_K.txt")) and "non-finite" in msg


@pytest.mark.parametrize("K, expected", [("1e9 0 80\n0 1e9 60\n0 0 1\n", "implausible focal length fx"),
                                         ("1e300 0 80\n0 150 60\n0 0 1\n", "implausible focal length fx"),
                                         ("150 0 80\n0 0.5 60\n0 0 1\n", "implausible focal length fy"),
                                         ("150 0 900\n0 150 60\n0 0 1\n", "principal point")])
def test_implausible_intrinsics_are_refused(sequence_copy, K, expected):
    """fx = 1e9 once tracked 29 of 30 frames as lost and ended in an empty mesh and a traceback."""
    (sequence_copy / "cam_K.txt").write_text(K)
    msg = only_problem(sequence_copy)
    assert msg.startswith(str(sequence_copy / "cam_K.txt")) and expected in msg


def test_missing_first_mask(sequence_copy):
    (sequence_copy / "masks" / f"{FIRST}.png").unlink()
    msg = only_problem(sequence_copy)
    assert msg.startswith(str(sequence_copy / "masks" / f"{FIRST}.png")) and "missing first-frame mask" in msg


def test_empty_first_mask(sequence_copy):
    path = sequence_copy / "masks" / f"{FIRST}.png"
    cv2.imwrite(str(path), np.zeros((240, 320), np.uint8))
    msg = only_problem(sequence_copy)
    assert msg.startswith(str(path)) and "empty" in msg


def test_several_problems_are_all_reported(sequence_copy):
    (sequence_copy / "depth" / "000005.png").unlink()
    (sequence_copy / "cam_K.txt").write_text("1 2 3")
    assert len(problems_of(sequence_copy)) == 2


def _rescale_depth(seq_dir: Path, factor: float) -> None:
    for path in sorted((seq_dir / "depth").glob("*.png")):
        depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float64)
        cv2.imwrite(str(path), np.clip(np.round(depth * factor), 0, 65535).astype(np.uint16))


def test_depth_in_metres_warns(sequence_copy):
    _rescale_depth(sequence_copy, 0.001 * 10)  # ~5 units for 0.5 m: centimetres at best
    seq = open_sequence(sequence_copy)
    assert len(seq.warnings) == 1 and "looks like metres" in str(seq.warnings[0])


def test_depth_in_tenth_mm_warns(sequence_copy):
    _rescale_depth(sequence_copy, 10.0)  # the wall at 1.1 m becomes 11000 units
    seq = open_sequence(sequence_copy)
    assert len(seq.warnings) == 1 and "finer units than millimetres" in str(seq.warnings[0])


def test_depth_scale_reads_tum_units_in_metres_and_the_store_keeps_mm(sequence_copy, tmp_path):
    """TUM RGB-D stores 5000 units per metre: with ``depth_scale=0.0002`` the depth is read right, no
    warning (without it the object reads 5x too far, 2.5 m: plausible, so no warning can catch it); an
    implausible scale is refused naming the depth folder."""
    original = open_sequence(sequence_copy)
    before_mm, before_m = original.depth_mm(3), original.depth_m(3)
    _rescale_depth(sequence_copy, 5.0)
    unscaled = open_sequence(sequence_copy).depth_m(3)
    np.testing.assert_allclose(unscaled[before_m > 0], 5 * before_m[before_m > 0], rtol=1e-3)
    tum = open_sequence(sequence_copy, depth_scale_m=0.0002)
    assert tum.warnings == [] and tum.depth_mm(3).dtype == np.uint16
    np.testing.assert_array_equal(tum.depth_mm(3), before_mm)
    np.testing.assert_allclose(tum.depth_m(3), before_m, atol=1e-6)
    from storage.store import RunStore
    from workflows.ingest import ingest_sequence

    ingest_sequence(str(sequence_copy), str(tmp_path / "run.zarr"), progress=False, depth_scale_m=0.0002)
    np.testing.assert_allclose(RunStore.open(tmp_path / "run.zarr", mode="r").depth_m(3), before_m, atol=1e-6)
    for bad in (0.0, -0.001, 1.0, float("nan")):
        with pytest.raises(SequenceError) as info:
            open_sequence(sequence_copy, depth_scale_m=bad)
        assert str(info.value.problems[0]).startswith(str(sequence_copy / "depth")) and "implausible" in str(info.value)


def test_bad_gt_pose_file(sequence_copy):
    (sequence_copy / "annotated_poses" / "000002.txt").write_text("1 0 0\n0 1 0\n")
    msg = only_problem(sequence_copy)
    assert "000002.txt" in msg and "4x4" in msg


def test_cli_prints_one_line_per_problem_and_exits_nonzero(sequence_copy, tmp_path):
    (sequence_copy / "depth" / "000005.png").unlink()
    gtr = Path(sys.executable).with_name("gtr")
    proc = subprocess.run([str(gtr), f"input={sequence_copy}", f"output={tmp_path / 'out'}"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.startswith("gtr: error:")]
    assert lines == [f"gtr: error: {sequence_copy / 'rgb' / '000005.png'}: has no depth image "
                     f"(expected depth/000005.png)"]
    assert "Traceback" not in proc.stderr


def test_occluder_masks_are_optional_per_frame_and_checked(sequence_copy):
    assert open_sequence(sequence_copy).occluder(0) is None  # no masks_occluder/ folder
    folder = sequence_copy / "masks_occluder"
    folder.mkdir()
    hand = np.zeros((240, 320), np.uint8)
    hand[100:200, 50:120] = 255
    cv2.imwrite(str(folder / "000002.png"), hand)
    seq = open_sequence(sequence_copy)
    assert seq.occluder(1) is None and np.count_nonzero(seq.occluder(2)) == 100 * 70
    cv2.imwrite(str(folder / "000003.png"), hand[:100])
    assert only_problem(sequence_copy) == (f"{folder / '000003.png'}: occluder mask size 320x100 does not match "
                                           "the frames' 320x240")
