"""Live use of gtr's tracker: one frame in, one pose out, as a camera loop would call it.

    .venv/bin/python examples/live_tracking.py --folder SEQ [--first-mask x0,y0,x1,y1] [--poses-out FILE]
    .venv/bin/python examples/live_tracking.py --realsense --first-mask x0,y0,x1,y1 [--frames 300]

``--realsense``: a RealSense camera (``pip install pyrealsense2``) streams colour and depth, depth aligned to
colour, 640x480 at 30 frames/s; the depth scale and the colour intrinsics come from the device. Otherwise
``--folder`` reads a sequence folder frame by frame as if it were a camera (images decoded in the loop).
Frame 0's mask: ``--first-mask`` (a box, or ``u,v`` for a point: :mod:`gtr.prompt_mask`), else the folder's
first mask. Every other frame's mask is propagated by the tracker. Prints one line per frame (pose
translation in metres, confidence, flags) and, at the end, the frames per second the loop reached
(decoding, tracking and printing together). ``--poses-out``: every pose as a row of 16 numbers (4x4
object-in-camera, row-major).

The API it shows::

    tracker = OnlineTracker(K, config)                 # K: 3x3 intrinsics, config: TrackerConfig
    result = tracker.step(rgb, depth_m, mask_or_None)  # rgb uint8 [H, W, 3], depth metres [H, W]
    result.ob_in_cam, result.confidence, result.flags  # 4x4 pose, 0..1, gtr.results.flag_names(flags)
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gtr.prompt_mask import mask_from_prompt, parse_prompt  # noqa: E402
from gtr.results import flag_names  # noqa: E402
from gtr.tracking.tracker import OnlineTracker  # noqa: E402


def folder_frames(root: Path, limit: int | None) -> tuple[np.ndarray, np.ndarray | None, Iterator]:
    """(K, frame 0's mask or None, an iterator of (rgb, depth metres)) read from a sequence folder."""
    from gtr.io.sequence import open_sequence

    seq = open_sequence(root, check_images=False, first_mask_required=False)
    count = len(seq) if limit is None else min(limit, len(seq))
    return seq.K, seq.mask(0), ((seq.rgb(i), seq.depth_m(i)) for i in range(count))


def realsense_frames(limit: int | None) -> tuple[np.ndarray, None, Iterator]:
    """(K, None, an iterator of (rgb, depth metres)) from the first RealSense camera, depth aligned to colour.
    Written against pyrealsense2's documented API; not run on a camera in this project's tests."""
    import pyrealsense2 as rs

    pipeline, config = rs.pipeline(), rs.config()
    config.enable_stream(rs.stream.color, 640, 480, rs.format.rgb8, 30)
    config.enable_stream(rs.stream.depth, 640, 480, rs.format.z16, 30)
    profile = pipeline.start(config)
    scale = profile.get_device().first_depth_sensor().get_depth_scale()  # metres per unit
    intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
    K = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
    align = rs.align(rs.stream.color)

    def frames() -> Iterator:
        try:
            index = 0
            while limit is None or index < limit:
                aligned = align.process(pipeline.wait_for_frames())
                colour, depth = aligned.get_color_frame(), aligned.get_depth_frame()
                if not colour or not depth:
                    continue
                yield np.asanyarray(colour.get_data()).copy(), np.asanyarray(depth.get_data()) * scale
                index += 1
        finally:
            pipeline.stop()

    return K, None, frames()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--folder", type=Path, help="a sequence folder read as if it were a camera")
    source.add_argument("--realsense", action="store_true", help="stream from a RealSense camera")
    parser.add_argument("--first-mask", help="frame 0's mask from a box x0,y0,x1,y1 or a point u,v (pixels)")
    parser.add_argument("--frames", type=int, default=None, help="stop after this many frames")
    parser.add_argument("--overrides", nargs="*", default=[], help="gtr config overrides, e.g. tracker=dense")
    parser.add_argument("--poses-out", type=Path, help="write every 4x4 pose as a row of 16 numbers")
    args = parser.parse_args()

    from workflows.heldout import composed_config  # the config `gtr input=... <overrides>` would track with

    K, mask, frames = realsense_frames(args.frames) if args.realsense else folder_frames(args.folder, args.frames)
    tracker = OnlineTracker(K, composed_config(args.overrides))
    poses, start = [], time.perf_counter()
    for index, (rgb, depth_m) in enumerate(frames):
        given = None
        if index == 0:
            if args.first_mask:
                values = [int(v) for v in args.first_mask.split(",")]
                mask = mask_from_prompt(rgb, depth_m, K, parse_prompt(values, rgb.shape[1], rgb.shape[0]))
            if mask is None:
                parser.error("frame 0 needs a mask: give --first-mask (the folder has no masks/ for frame 0)")
            given = mask
        result = tracker.step(rgb, depth_m, given, index=index)
        poses.append(result.ob_in_cam)
        x, y, z = result.ob_in_cam[:3, 3]
        print(f"{index:5d}  t = ({x:+.4f}, {y:+.4f}, {z:+.4f}) m  confidence {result.confidence:.2f}  "
              f"{' '.join(flag_names(result.flags))}", flush=True)
    seconds = time.perf_counter() - start
    if args.poses_out:
        np.savetxt(args.poses_out, np.stack(poses).reshape(len(poses), 16), fmt="%.10f")
    print(f"{len(poses)} frames in {seconds:.1f} s: {len(poses) / max(seconds, 1e-9):.1f} frames/s "
          f"(decoding + tracking + printing)")


if __name__ == "__main__":
    main()
