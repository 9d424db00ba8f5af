"""Intel RealSense ``.bag`` recordings → the sequence layout (``gtr convert realsense BAG DST``).

A RealSense bag (written by ``rs-record``, the RealSense Viewer or librealsense's recorder; ROS 1 bag
format, read with ``rosbags``) keeps each stream in the camera's own geometry:

- ``/device_0/sensor_<s>/Color_0/image/data`` and ``.../Depth_0/image/data`` (``sensor_msgs/Image``:
  rgb8 / bgr8 / rgba8 / bgra8 colour; 16UC1 depth in the depth sensor's units);
- ``.../<stream>/info/camera_info`` (``sensor_msgs/CameraInfo``: each stream's K and size);
- ``.../<stream>/tf/<group>`` (``geometry_msgs/Transform``): the extrinsics from the group's reference
  stream to that stream, p_stream = R p_reference + t, metres (librealsense's ``rs2_extrinsics``);
- ``/device_0/sensor_<s>/option/Depth Units/value`` (``std_msgs/Float32``): metres per depth unit
  (0.001 on the D400 series, 0.0001 or 0.000125 on others and when changed by the user).

The depth is aligned to the colour camera here, as librealsense's ``rs2::align`` does: every depth pixel
is lifted with the depth camera's K, moved by the depth → colour extrinsics, and its footprint (the two
corners of the pixel, projected) filled in the colour image, the nearest surface winning; the value
written is the depth along the colour camera's axis (librealsense keeps the depth camera's). Lens
distortion is not modelled: both streams are taken as pinhole (the D400 colour stream reports
Brown–Conrady coefficients of order 1e-3–1e-1; a recording with non-zero coefficients is converted
with a warning). Colour and depth are paired by header time within ``max_dt_s``, as ``gtr convert
rosbag`` does; ``timestamps.txt`` keeps both stamps. No masks are written.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gtr.errors import Problem, SequenceError
from gtr.geometry import make_pose, project, transform_points
from gtr.io.rosbag import BagConversion, camera_matrix, open_bag, write_paired_frames

STREAM = re.compile(r"^/device_(\d+)/sensor_(\d+)/(Color|Depth)_0/image/data$")
MAX_FOOTPRINT_PX = 4  # a depth pixel covers at most this many colour pixels per axis (coarser depth than colour)


@dataclass(frozen=True)
class RealSenseStreams:
    """What a RealSense bag says about its colour and depth streams."""

    colour_topic: str
    depth_topic: str
    colour_K: np.ndarray
    colour_size: tuple[int, int]      # (width, height)
    depth_K: np.ndarray
    depth_to_colour: np.ndarray       # 4x4, metres: p_colour = T p_depth
    depth_units_m: float
    distortion: np.ndarray            # the colour stream's reported coefficients


def _first_message(reader, topic: str):
    connections = [c for c in reader.connections if c.topic == topic]
    for connection, _, raw in reader.messages(connections=connections):
        return reader.deserialize(raw, connection.msgtype)
    return None


def _transform(message) -> np.ndarray:
    """4x4 of a ``geometry_msgs/Transform`` (unit quaternion x, y, z, w)."""
    from scipy.spatial.transform import Rotation

    q, t = message.rotation, message.translation
    return make_pose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), np.array([t.x, t.y, t.z]))


def read_streams(reader, bag: Path) -> RealSenseStreams:
    """The colour and depth streams of an open RealSense bag; ``SequenceError`` naming what is missing."""
    topics = {c.topic for c in reader.connections}
    streams = {}
    for topic in sorted(topics):
        found = STREAM.match(topic)
        if found and found.group(1) == "0":
            streams.setdefault(found.group(3), topic)
    missing = [kind for kind in ("Color", "Depth") if kind not in streams]
    if missing:
        raise SequenceError([Problem(bag, f"no /device_0/sensor_*/{kind}_0/image/data stream: not a RealSense bag "
                                          f"with {kind.lower()} (it has {len(topics)} topics; for other bags use "
                                          "gtr convert rosbag)") for kind in missing])
    problems, info, extrinsics = [], {}, {}
    for kind, topic in streams.items():
        prefix = topic[: -len("/image/data")]
        message = _first_message(reader, f"{prefix}/info/camera_info")
        if message is None:
            problems.append(Problem(bag, f"{prefix}/info/camera_info: no CameraInfo message"))
        info[kind] = message
        tf_topics = sorted(t for t in topics if t.startswith(f"{prefix}/tf/"))
        if not tf_topics:
            problems.append(Problem(bag, f"{prefix}/tf/*: no extrinsics of the {kind.lower()} stream"))
        else:
            extrinsics[kind] = (tf_topics[0].rsplit("/", 1)[1], _first_message(reader, tf_topics[0]))
    if problems:
        raise SequenceError(problems)
    if extrinsics["Color"][0] != extrinsics["Depth"][0]:
        raise SequenceError([Problem(bag, f"colour and depth extrinsics are given to different reference streams "
                                          f"({extrinsics['Color'][0]} and {extrinsics['Depth'][0]})")])
    depth_sensor = STREAM.match(streams["Depth"]).group(2)
    units = None
    for name in ("Depth Units", "Depth_Units"):  # librealsense writes the option's name with spaces, later with _
        topic = f"/device_0/sensor_{depth_sensor}/option/{name}/value"
        message = _first_message(reader, topic) if topic in topics else None
        if message is not None:
            units = float(message.data)
            break
    if units is None or not units > 0:
        raise SequenceError([Problem(bag, f"/device_0/sensor_{depth_sensor}/option/Depth Units/value: "
                                          "no depth unit recorded")])
    colour = info["Color"]
    distortion = np.asarray(getattr(colour, "D", getattr(colour, "d", [])), np.float64)
    return RealSenseStreams(streams["Color"], streams["Depth"], camera_matrix(colour),
                            (int(colour.width), int(colour.height)), camera_matrix(info["Depth"]),
                            _transform(extrinsics["Color"][1]) @ np.linalg.inv(_transform(extrinsics["Depth"][1])),
                            units, distortion)


def align_depth_to_colour(depth_m: np.ndarray, depth_K: np.ndarray, colour_K: np.ndarray,
                          depth_to_colour: np.ndarray, colour_size: tuple[int, int]) -> np.ndarray:
    """[H_c, W_c] metres: the depth image seen from the colour camera (0 = no depth). Each depth pixel's
    square footprint (corners at ±0.5 px, lifted at its depth, moved by ``depth_to_colour``, projected
    with ``colour_K``) is filled with its colour-camera depth; where footprints overlap the nearer wins."""
    width, height = colour_size
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u].astype(np.float64)

    def into_colour(du: float, dv: float) -> np.ndarray:
        x = (u + du - depth_K[0, 2]) / depth_K[0, 0] * z
        y = (v + dv - depth_K[1, 2]) / depth_K[1, 1] * z
        return transform_points(depth_to_colour, np.stack([x, y, z], axis=1))

    centre = into_colour(0.0, 0.0)
    corners = [into_colour(du, dv) for du in (-0.5, 0.5) for dv in (-0.5, 0.5)]
    ok = (centre[:, 2] > 0) & np.logical_and.reduce([c[:, 2] > 0 for c in corners])
    centre, corners = centre[ok], [c[ok] for c in corners]

    # The footprint's bounding box over its four corners (a turned square: two corners would leave gaps
    # between neighbours), and the colour pixels whose centre (integer) it covers.
    us, vs = zip(*(project(c, colour_K).T for c in corners))
    col0, col1 = np.ceil(np.min(us, axis=0)).astype(np.int64), np.floor(np.max(us, axis=0)).astype(np.int64)
    row0, row1 = np.ceil(np.min(vs, axis=0)).astype(np.int64), np.floor(np.max(vs, axis=0)).astype(np.int64)
    uc, vc = project(centre, colour_K).T  # a footprint narrower than a colour pixel still lands on the pixel under its centre
    thin_u, thin_v = col1 < col0, row1 < row0
    col0[thin_u] = col1[thin_u] = np.round(uc[thin_u]).astype(np.int64)
    row0[thin_v] = row1[thin_v] = np.round(vc[thin_v]).astype(np.int64)
    out = np.full(width * height, np.inf)
    zc = centre[:, 2]
    for dy in range(MAX_FOOTPRINT_PX):
        for dx in range(MAX_FOOTPRINT_PX):
            col, row = col0 + dx, row0 + dy
            inside = (col <= col1) & (row <= row1) & (col >= 0) & (row >= 0) & (col < width) & (row < height)
            np.minimum.at(out, row[inside] * width + col[inside], zc[inside])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(height, width)


def convert_realsense(bag: str | Path, dst: str | Path, max_dt_s: float = 0.02) -> tuple[BagConversion,
                                                                                         RealSenseStreams]:
    """Write a RealSense bag's colour frames with their depth aligned to the colour camera to ``dst``
    (module docstring); returns what was written and what the bag said about its streams."""
    bag = Path(bag)
    reader = open_bag(bag)
    try:
        streams = read_streams(reader, bag)

        def aligned(depth_m: np.ndarray) -> np.ndarray:
            return align_depth_to_colour(depth_m, streams.depth_K, streams.colour_K, streams.depth_to_colour,
                                         streams.colour_size)

        done = write_paired_frames(reader, bag, dst, streams.colour_topic, streams.depth_topic, max_dt_s,
                                   streams.depth_units_m, K=streams.colour_K, align_depth=aligned)
        return done, streams
    finally:
        reader.close()
