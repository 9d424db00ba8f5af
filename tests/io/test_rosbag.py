"""ROS 1 / ROS 2 bags written with rosbags round-trip through ``gtr convert rosbag`` and track the same."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gtr.errors import SequenceError
from gtr.io.rosbag import convert_rosbag
from gtr.io.sequence import open_sequence

pytest.importorskip("rosbags")

GTR = str(Path(sys.executable).with_name("gtr"))
TOPICS = ("/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw", "/camera/color/camera_info")


def _write_bag(seq, path: Path, ros: int, depth_offset_ns: int = 5_000_000) -> None:
    """The sequence's frames as rgb8 colour, 16UC1 mm depth (stamped ``depth_offset_ns`` later) and one
    CameraInfo, 30 frames/s from t = 100 s; one extra colour frame at the end has no depth."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    types = store.types
    Image, Info = types["sensor_msgs/msg/Image"], types["sensor_msgs/msg/CameraInfo"]
    Header, Time = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    Roi = types["sensor_msgs/msg/RegionOfInterest"]

    def header(ns: int):
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        return Header(seq=0, stamp=stamp, frame_id="camera") if ros == 1 else Header(stamp=stamp, frame_id="camera")

    def image(ns: int, array: np.ndarray, encoding: str):
        data = np.ascontiguousarray(array).view(np.uint8).reshape(-1)
        return Image(header=header(ns), height=array.shape[0], width=array.shape[1], encoding=encoding,
                     is_bigendian=0, step=array.shape[1] * array.itemsize * (3 if array.ndim == 3 else 1), data=data)

    matrix = dict(zip(("D", "K", "R", "P") if ros == 1 else ("d", "k", "r", "p"),
                      (np.zeros(5), seq.K.reshape(-1).astype(np.float64), np.eye(3).reshape(-1),
                       np.hstack([seq.K, np.zeros((3, 1))]).reshape(-1))))
    info = Info(header=header(100 * 10**9), height=seq.height, width=seq.width, distortion_model="plumb_bob",
                binning_x=0, binning_y=0, roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
                **matrix)
    serialize = store.serialize_ros1 if ros == 1 else store.serialize_cdr
    if ros == 1:
        from rosbags.rosbag1 import Writer
        writer = Writer(path)
    else:
        from rosbags.rosbag2 import Writer
        writer = Writer(path, version=9)
    with writer:
        connections = [writer.add_connection(topic, msgtype.__msgtype__, typestore=store)
                       for topic, msgtype in zip(TOPICS, (Image, Image, Info))]
        writer.write(connections[2], 100 * 10**9, serialize(info, Info.__msgtype__))
        for i in range(len(seq) + 1):
            ns = 100 * 10**9 + i * 33_333_333
            rgb = seq.rgb(min(i, len(seq) - 1))
            writer.write(connections[0], ns, serialize(image(ns, rgb, "rgb8"), Image.__msgtype__))
            if i < len(seq):
                depth = np.asarray(seq.depth_mm(i), np.uint16)
                writer.write(connections[1], ns + depth_offset_ns,
                             serialize(image(ns + depth_offset_ns, depth, "16UC1"), Image.__msgtype__))


@pytest.mark.parametrize("ros", [1, 2])
def test_a_bag_round_trips_and_tracks_as_the_folder_it_was_made_from(small_sequence, tmp_path, ros):
    from workflows.heldout import composed_config, track_sequence

    seq = open_sequence(small_sequence)
    bag = tmp_path / ("seq.bag" if ros == 1 else "seq_bag")
    _write_bag(seq, bag, ros)
    out = tmp_path / "converted"
    done = subprocess.run([GTR, "convert", "rosbag", str(bag), str(out), "--rgb", TOPICS[0], "--depth", TOPICS[1],
                           "--info", TOPICS[2]], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"{len(seq)} frames" in done.stdout and "1 colour frame(s) without depth" in done.stdout, done.stdout
    shutil.copy(small_sequence / "masks" / "000000.png", out / "masks" / "000000.png")
    converted = open_sequence(out)
    assert len(converted) == len(seq)
    np.testing.assert_array_equal(converted.K, seq.K)
    for i in range(len(seq)):
        np.testing.assert_array_equal(converted.rgb(i), seq.rgb(i))
        np.testing.assert_array_equal(converted.depth_m(i), seq.depth_m(i))
    stamps = np.loadtxt(out / "timestamps.txt", usecols=(1, 2))
    np.testing.assert_allclose(stamps[:, 1] - stamps[:, 0], 0.005, atol=1e-6)
    np.testing.assert_allclose(stamps[:, 0], 100 + np.arange(len(seq)) * 0.033333333, atol=1e-6)
    config = composed_config([])
    first_only = [track_sequence(s, config, first_mask_only=True)["poses"] for s in (seq, converted)]
    np.testing.assert_allclose(first_only[1], first_only[0], atol=1e-9)


def test_bad_bags_and_topics_say_what_is_wrong(small_sequence, tmp_path):
    seq = open_sequence(small_sequence)
    bag = tmp_path / "seq_bag"
    _write_bag(seq, bag, 2, depth_offset_ns=10 * 10**9)  # depth 10 s late: nothing pairs
    with pytest.raises(SequenceError, match="has no topic /nope"):
        convert_rosbag(bag, tmp_path / "a", TOPICS[0], "/nope", TOPICS[2])
    with pytest.raises(SequenceError, match="no colour frame has a depth frame within 20 ms"):
        convert_rosbag(bag, tmp_path / "b", *TOPICS)
    assert convert_rosbag(bag, tmp_path / "c", *TOPICS, max_dt_s=10.01).skipped == 0
    with pytest.raises(SequenceError, match="bag not found"):
        convert_rosbag(tmp_path / "missing.bag", tmp_path / "d", *TOPICS)
