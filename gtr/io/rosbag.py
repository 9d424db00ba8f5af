"""ROS 1 and ROS 2 bags → the sequence layout (``gtr convert rosbag BAG DST --rgb T --depth T --info T``).

Read with ``rosbags`` (pure Python, both bag versions). Colour: ``sensor_msgs/Image`` (rgb8, bgr8, rgba8,
bgra8, mono8) or ``sensor_msgs/CompressedImage`` (JPEG/PNG). Depth: ``sensor_msgs/Image`` ``16UC1`` (units of
``depth_scale_m``, 1 mm by default, as RealSense, Azure Kinect and Orbbec drivers publish) or ``32FC1``
(metres); it must already be registered to the colour camera (e.g. RealSense's
``aligned_depth_to_color``) — same size as colour. Intrinsics: K of the first ``sensor_msgs/CameraInfo``
on ``--info``. Each colour frame is paired with the depth frame nearest in header time, within
``max_dt_s``; colour frames without one are skipped (counted). Two passes over the bag (stamps, then
images), so that only the frames in flight are held in memory, not the recording. Frame ids are 000000, 000001, ...;
``timestamps.txt`` holds ``frame_id colour_stamp_s depth_stamp_s`` per frame. No masks are written: give
one per frame in ``masks/`` or run with ``first_mask=[x0,y0,x1,y1]``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from gtr.errors import Problem, SequenceError
from gtr.io.writer import SequenceWriter, frame_name

DEPTH_MM = 0.001


@dataclass(frozen=True)
class BagConversion:
    """What a conversion wrote: frames, colour frames skipped for want of depth, the output folder."""

    root: Path
    frames: int
    skipped: int


def stamp_s(message) -> float:
    """Header time of a ROS 1 or ROS 2 message, seconds."""
    stamp = message.header.stamp
    nanos = getattr(stamp, "nanosec", None)
    return float(stamp.sec) + 1e-9 * float(nanos if nanos is not None else stamp.nsec)


def decode_colour(message, msgtype: str) -> np.ndarray:
    """[H, W, 3] uint8 RGB of an Image or CompressedImage message."""
    if msgtype.endswith("CompressedImage"):
        image = cv2.imdecode(np.frombuffer(bytes(message.data), np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"compressed colour in format {message.format!r} does not decode")
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    encoding = message.encoding.lower()
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}.get(encoding)
    if channels is None:
        raise ValueError(f"colour encoding {message.encoding!r} is not supported (rgb8, bgr8, rgba8, bgra8, mono8)")
    rows = np.frombuffer(bytes(message.data), np.uint8).reshape(message.height, message.step)
    image = rows[:, :message.width * channels].reshape(message.height, message.width, channels)
    if encoding == "mono8":
        return np.repeat(image, 3, axis=2)
    if encoding.startswith("bgr"):
        image = image[..., 2::-1]
    return np.ascontiguousarray(image[..., :3])


def decode_depth_m(message, depth_scale_m: float = DEPTH_MM) -> np.ndarray:
    """[H, W] float64 metres (0 = no depth) of a 16UC1 (× ``depth_scale_m``) or 32FC1 (metres) Image."""
    encoding = message.encoding.upper()
    if encoding in ("16UC1", "MONO16"):
        dtype, scale = np.dtype(np.uint16), depth_scale_m
    elif encoding == "32FC1":
        dtype, scale = np.dtype(np.float32), 1.0
    else:
        raise ValueError(f"depth encoding {message.encoding!r} is not supported (16UC1 or 32FC1)")
    if message.is_bigendian:
        dtype = dtype.newbyteorder(">")
    rows = np.frombuffer(bytes(message.data), np.uint8).reshape(message.height, message.step)
    depth = rows[:, :message.width * dtype.itemsize].copy().view(dtype).reshape(message.height, message.width)
    metres = depth.astype(np.float64) * scale
    metres[~np.isfinite(metres) | (metres < 0)] = 0.0
    return metres


def camera_matrix(message) -> np.ndarray:
    """3x3 K of a ROS 1 (``K``) or ROS 2 (``k``) CameraInfo."""
    values = getattr(message, "k", None)
    if values is None:
        values = message.K
    return np.asarray(values, np.float64).reshape(3, 3)


def open_bag(bag: Path):
    """An opened rosbags ``AnyReader`` over a ROS 1 bag file or a ROS 2 bag folder; ``SequenceError`` naming
    the bag when it is missing or unreadable."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not bag.exists():
        raise SequenceError([Problem(bag, "bag not found")])
    try:
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises its own error types per version
        raise SequenceError([Problem(bag, f"cannot be read as a ROS 1 or ROS 2 bag: {exc}")]) from None
    return reader


def convert_rosbag(bag: str | Path, dst: str | Path, rgb_topic: str, depth_topic: str, info_topic: str,
                   max_dt_s: float = 0.02, depth_scale_m: float = DEPTH_MM) -> BagConversion:
    """Write the bag's paired colour and depth frames to ``dst`` in the sequence layout (module docstring).
    Problems (no such bag or topic, no CameraInfo, an unsupported encoding, sizes that differ, no pair
    within ``max_dt_s``) raise ``SequenceError`` naming the bag."""
    bag = Path(bag)
    reader = open_bag(bag)
    try:
        return write_paired_frames(reader, bag, dst, rgb_topic, depth_topic, max_dt_s, depth_scale_m,
                                   info_topic=info_topic)
    finally:
        reader.close()


def write_paired_frames(reader, bag: Path, dst: str | Path, rgb_topic: str, depth_topic: str, max_dt_s: float,
                        depth_scale_m: float, info_topic: str | None = None, K: np.ndarray | None = None,
                        align_depth: Callable[[np.ndarray], np.ndarray] | None = None) -> BagConversion:
    """The conversion itself, on an open reader: K from the first CameraInfo on ``info_topic`` (or ``K``
    given), colour and depth paired by header time within ``max_dt_s``, each depth image (metres) passed
    through ``align_depth`` (e.g. into the colour camera) before it is written."""
    topics = {c.topic: c for c in reader.connections}
    missing = [t for t in (rgb_topic, depth_topic, info_topic) if t is not None and t not in topics]
    if missing:
        raise SequenceError([Problem(bag, f"has no topic {t} (it has: {', '.join(sorted(topics))})")
                             for t in missing])
    wanted = [c for c in reader.connections if c.topic in (rgb_topic, depth_topic, info_topic)]
    # Pass 1: header stamps only (no image is kept), and the pairing.
    colour_times, depth_times = [], []
    for connection, _, raw in reader.messages(connections=wanted):
        message = reader.deserialize(raw, connection.msgtype)
        if connection.topic == info_topic:
            K = camera_matrix(message) if K is None else K
        else:
            (colour_times if connection.topic == rgb_topic else depth_times).append(stamp_s(message))
    if K is None:
        raise SequenceError([Problem(bag, f"{info_topic}: no CameraInfo message")])
    if not colour_times or not depth_times:
        raise SequenceError([Problem(bag, f"{rgb_topic if not colour_times else depth_topic}: no messages")])
    depth_array = np.array(depth_times)
    pairs: dict[int, int] = {}  # colour message k -> depth message j
    for k, time_s in enumerate(colour_times):
        j = int(np.argmin(np.abs(depth_array - time_s)))
        if abs(depth_array[j] - time_s) <= max_dt_s:
            pairs[k] = j
    if not pairs:
        raise SequenceError([Problem(bag, f"no colour frame has a depth frame within {max_dt_s * 1000:g} ms")])
    names = {k: frame_name(n) for n, k in enumerate(sorted(pairs))}
    needed = {}  # depth message j -> the colour messages that take it
    for k, j in pairs.items():
        needed.setdefault(j, []).append(k)
    # Pass 2: each frame written once both halves have been read; only those in flight are held.
    writer = SequenceWriter(dst, K)
    colours: dict[int, np.ndarray] = {}
    depths: dict[int, np.ndarray] = {}
    left = {j: len(ks) for j, ks in needed.items()}
    counts = {rgb_topic: -1, depth_topic: -1}

    def write(k: int) -> None:
        j = pairs[k]
        rgb, metres = colours.pop(k), depths[j]
        if metres.shape != rgb.shape[:2]:
            raise SequenceError([Problem(bag, f"{depth_topic} is {metres.shape[1]}x{metres.shape[0]}, "
                                              f"{rgb_topic} {rgb.shape[1]}x{rgb.shape[0]}: the depth must be "
                                              "registered to the colour camera (e.g. aligned_depth_to_color)")])
        writer.write(names[k], rgb, np.clip(np.round(metres * 1000.0), 0, 65535).astype(np.uint16))
        left[j] -= 1
        if not left[j]:
            del depths[j]

    for connection, _, raw in reader.messages(connections=[c for c in wanted if c.topic != info_topic]):
        counts[connection.topic] += 1
        index = counts[connection.topic]
        try:
            if connection.topic == rgb_topic and index in pairs:
                colours[index] = decode_colour(reader.deserialize(raw, connection.msgtype), connection.msgtype)
                if pairs[index] in depths:
                    write(index)
            elif connection.topic == depth_topic and index in needed:
                metres = decode_depth_m(reader.deserialize(raw, connection.msgtype), depth_scale_m)
                depths[index] = align_depth(metres) if align_depth is not None else metres
                for k in needed[index]:
                    if k in colours:
                        write(k)
        except ValueError as exc:
            raise SequenceError([Problem(bag, str(exc))]) from None
    lines = [f"{names[k]} {colour_times[k]:.9f} {depth_times[pairs[k]]:.9f}" for k in sorted(pairs)]
    (Path(dst) / "timestamps.txt").write_text("# frame_id colour_stamp_s depth_stamp_s\n" + "\n".join(lines) + "\n")
    written, skipped = len(pairs), len(colour_times) - len(pairs)
    return BagConversion(Path(dst), written, skipped)
