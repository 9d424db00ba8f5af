"""RealSense bags in librealsense's layout, written with rosbags, convert with the depth aligned to colour."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gtr.errors import SequenceError
from gtr.io.realsense import convert_realsense
from gtr.io.sequence import open_sequence

pytest.importorskip("rosbags")

GTR = str(Path(sys.executable).with_name("gtr"))
DEPTH_K = np.array([[212.0, 0.0, 211.5], [0.0, 212.0, 119.5], [0.0, 0.0, 1.0]])      # 424 x 240
COLOUR_K = np.array([[615.0, 0.0, 321.0], [0.0, 615.0, 238.0], [0.0, 0.0, 1.0]])     # 640 x 480
DEPTH_SIZE, COLOUR_SIZE = (424, 240), (640, 480)
UNITS_M = 0.0001
# Colour from depth (librealsense's depth -> colour extrinsics): 15 mm along x and half a degree of turn.
DEPTH_TO_COLOUR = np.eye(4)
DEPTH_TO_COLOUR[:3, :3] = Rotation.from_euler("xyz", [0.3, -0.5, 0.2], degrees=True).as_matrix()
DEPTH_TO_COLOUR[:3, 3] = [0.0148, 0.0002, -0.0004]
SQUARE = (-0.06, 0.05, -0.05, 0.04, 0.55)   # x0, x1, y0, y1, z of a square in front (depth camera frame)


def scene_depth(K: np.ndarray, size: tuple[int, int], cam_in_depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(depth along the camera's axis [H, W] m, on-square [H, W] bool) of the test scene — a tilted wall
    z = 0.85 + 0.15 x and a square in front of it, both in the depth camera's frame — seen by a camera at
    ``cam_in_depth`` (4x4), by ray casting."""
    width, height = size
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    origin, direction = cam_in_depth[:3, 3], rays @ cam_in_depth[:3, :3].T
    # wall: o_z + s d_z = 0.85 + 0.15 (o_x + s d_x)
    s_wall = (0.85 + 0.15 * origin[0] - origin[2]) / (direction[..., 2] - 0.15 * direction[..., 0])
    x0, x1, y0, y1, z = SQUARE
    s_square = (z - origin[2]) / direction[..., 2]
    hit = origin + s_square[..., None] * direction
    on_square = (hit[..., 0] >= x0) & (hit[..., 0] <= x1) & (hit[..., 1] >= y0) & (hit[..., 1] <= y1)
    s = np.where(on_square, s_square, s_wall)
    return s * rays[..., 2], on_square   # the rays have unit z in the camera: depth = s


def write_realsense_bag(path: Path, frames: int = 3, depth_units: bool = True, colour: bool = True) -> list[np.ndarray]:
    """A ROS 1 bag in rs-record's layout; returns the colour images written."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    Image, Info = types["sensor_msgs/msg/Image"], types["sensor_msgs/msg/CameraInfo"]
    Header, Time = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]
    Roi, Float32 = types["sensor_msgs/msg/RegionOfInterest"], types["std_msgs/msg/Float32"]
    Transform, Vector3 = types["geometry_msgs/msg/Transform"], types["geometry_msgs/msg/Vector3"]
    Quaternion = types["geometry_msgs/msg/Quaternion"]

    def header(ns: int):
        return Header(seq=0, stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="0")

    def image(ns: int, array: np.ndarray, encoding: str):
        data = np.ascontiguousarray(array).view(np.uint8).reshape(-1)
        return Image(header=header(ns), height=array.shape[0], width=array.shape[1], encoding=encoding,
                     is_bigendian=0, step=array.shape[1] * array.itemsize * (3 if array.ndim == 3 else 1), data=data)

    def info(K: np.ndarray, size: tuple[int, int]):
        return Info(header=header(10**9), height=size[1], width=size[0], distortion_model="Brown Conrady",
                    D=np.zeros(5), K=K.reshape(-1), R=np.eye(3).reshape(-1),
                    P=np.hstack([K, np.zeros((3, 1))]).reshape(-1), binning_x=0, binning_y=0,
                    roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))

    def transform(T: np.ndarray):
        x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
        return Transform(translation=Vector3(x=T[0, 3], y=T[1, 3], z=T[2, 3]), rotation=Quaternion(x=x, y=y, z=z, w=w))

    depth_m, _ = scene_depth(DEPTH_K, DEPTH_SIZE, np.eye(4))
    depth_raw = np.round(depth_m / UNITS_M).astype(np.uint16)
    rng = np.random.default_rng(3)
    colours = []
    with Writer(path) as writer:
        def put(topic: str, msgtype, message, ns: int = 10**9) -> None:
            connection = connections.get(topic) or writer.add_connection(topic, msgtype.__msgtype__, typestore=store)
            connections[topic] = connection
            writer.write(connection, ns, store.serialize_ros1(message, msgtype.__msgtype__))

        connections: dict = {}
        put("/device_0/sensor_0/Depth_0/info/camera_info", Info, info(DEPTH_K, DEPTH_SIZE))
        put("/device_0/sensor_0/Depth_0/tf/0", Transform, transform(np.eye(4)))
        if depth_units:
            put("/device_0/sensor_0/option/Depth Units/value", Float32, Float32(data=UNITS_M))
        if colour:
            put("/device_0/sensor_1/Color_0/info/camera_info", Info, info(COLOUR_K, COLOUR_SIZE))
            put("/device_0/sensor_1/Color_0/tf/0", Transform, transform(DEPTH_TO_COLOUR))
        for i in range(frames):
            ns = 2 * 10**9 + i * 33_333_333
            put("/device_0/sensor_0/Depth_0/image/data", Image, image(ns + 3_000_000, depth_raw, "mono16"), ns)
            rgb = rng.integers(0, 256, (COLOUR_SIZE[1], COLOUR_SIZE[0], 3), dtype=np.uint8)
            colours.append(rgb)
            if colour:
                put("/device_0/sensor_1/Color_0/image/data", Image, image(ns, rgb, "rgb8"), ns)
    return colours


def test_a_realsense_bag_converts_with_its_depth_in_the_colour_camera(tmp_path):
    bag = tmp_path / "scan.bag"
    colours = write_realsense_bag(bag)
    out = tmp_path / "seq"
    done = subprocess.run([GTR, "convert", "realsense", str(bag), str(out)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "wrote 3 frames" in done.stdout and "depth units 0.0001 m" in done.stdout, done.stdout
    assert "640x480 colour camera (14.8 mm apart)" in done.stdout, done.stdout
    mask = np.zeros((COLOUR_SIZE[1], COLOUR_SIZE[0]), np.uint8)
    mask[200:300, 250:350] = 255
    (out / "masks").mkdir(exist_ok=True)
    cv2.imwrite(str(out / "masks" / "000000.png"), mask)
    seq = open_sequence(out)
    assert len(seq) == 3 and (seq.width, seq.height) == COLOUR_SIZE
    np.testing.assert_array_equal(seq.K, COLOUR_K)
    stamps = np.loadtxt(out / "timestamps.txt", usecols=(1, 2))
    np.testing.assert_allclose(stamps[:, 1] - stamps[:, 0], 0.003, atol=1e-6)
    truth, on_square = scene_depth(COLOUR_K, COLOUR_SIZE, np.linalg.inv(DEPTH_TO_COLOUR))
    judged = _seen_by_depth_camera(truth, on_square)
    assert judged.mean() > 0.8
    for i in range(len(seq)):
        np.testing.assert_array_equal(seq.rgb(i), colours[i])
        aligned = seq.depth_m(i)
        assert aligned[judged].all(), (aligned[judged] == 0).sum()   # no hole where the depth camera sees
        error = np.abs(aligned[judged] - truth[judged])
        # mm in the PNG (0.5 mm), 0.1 mm units, and a footprint's slope across the tilted wall
        assert np.percentile(error, 99.5) <= 0.0011 and error.max() <= 0.002, (np.percentile(error, 99.5), error.max())
        assert (aligned[judged & on_square] < SQUARE[4] + 0.002).all()   # the square occludes the wall
    # The extrinsics' direction matters: the same depth aligned with the inverse puts the square's outline
    # about 17 px off (15 mm at 0.55 m), so many judged pixels get the other surface.
    from gtr.io.realsense import align_depth_to_colour

    depth_m, _ = scene_depth(DEPTH_K, DEPTH_SIZE, np.eye(4))
    wrong = align_depth_to_colour(depth_m, DEPTH_K, COLOUR_K, np.linalg.inv(DEPTH_TO_COLOUR), COLOUR_SIZE)
    assert (np.abs(wrong[judged] - truth[judged]) > 0.05).sum() > 1000


def _seen_by_depth_camera(truth: np.ndarray, on_square: np.ndarray, margin_px: int = 3) -> np.ndarray:
    """Colour pixels whose surface point the depth camera sees (inside its image, not behind the square from
    its viewpoint) and that lie ``margin_px`` away from the square's outline in the colour image."""
    from scipy.ndimage import binary_erosion

    height, width = truth.shape
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    points = np.stack([(u - COLOUR_K[0, 2]) / COLOUR_K[0, 0] * truth, (v - COLOUR_K[1, 2]) / COLOUR_K[1, 1] * truth,
                       truth], axis=-1)
    colour_to_depth = np.linalg.inv(DEPTH_TO_COLOUR)
    in_depth = points @ colour_to_depth[:3, :3].T + colour_to_depth[:3, 3]
    du = DEPTH_K[0, 0] * in_depth[..., 0] / in_depth[..., 2] + DEPTH_K[0, 2]
    dv = DEPTH_K[1, 1] * in_depth[..., 1] / in_depth[..., 2] + DEPTH_K[1, 2]
    inside = (du >= margin_px) & (du <= DEPTH_SIZE[0] - 1 - margin_px) & (dv >= margin_px) & \
        (dv <= DEPTH_SIZE[1] - 1 - margin_px)
    depth_view, _ = scene_depth(DEPTH_K, DEPTH_SIZE, np.eye(4))
    col = np.clip(np.round(du).astype(int), 0, DEPTH_SIZE[0] - 1)
    row = np.clip(np.round(dv).astype(int), 0, DEPTH_SIZE[1] - 1)
    visible = np.abs(depth_view[row, col] - in_depth[..., 2]) < 0.005
    visible = binary_erosion(visible, iterations=margin_px)   # off the edge of the square's shadow
    outline_free = binary_erosion(on_square, iterations=margin_px) | binary_erosion(~on_square, iterations=margin_px)
    return inside & visible & outline_free


def test_realsense_bags_that_lack_something_say_what(tmp_path):
    no_units = tmp_path / "no_units.bag"
    write_realsense_bag(no_units, frames=1, depth_units=False)
    with pytest.raises(SequenceError, match="Depth Units/value: no depth unit recorded"):
        convert_realsense(no_units, tmp_path / "a")
    depth_only = tmp_path / "depth_only.bag"
    write_realsense_bag(depth_only, frames=1, colour=False)
    with pytest.raises(SequenceError, match="no /device_0/sensor_\\*/Color_0/image/data stream"):
        convert_realsense(depth_only, tmp_path / "b")
    with pytest.raises(SequenceError, match="bag not found"):
        convert_realsense(tmp_path / "missing.bag", tmp_path / "c")
