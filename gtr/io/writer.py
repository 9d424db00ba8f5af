"""Writer for the sequence layout (README "Input: a sequence folder"; used by the synthetic generator and converters)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


class SequenceWriter:
    """Writes frames as ``rgb/``, ``depth/`` (uint16 mm), ``masks/``, ``annotated_poses/`` and ``cam_K.txt``."""

    def __init__(self, root: str | Path, K: np.ndarray):
        self.root = Path(root)
        for sub in ("rgb", "depth", "masks"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        np.savetxt(self.root / "cam_K.txt", np.asarray(K, dtype=np.float64), fmt="%.8f")

    def write(
        self,
        frame_id: str,
        rgb: np.ndarray,
        depth_mm: np.ndarray,
        mask: np.ndarray | None = None,
        ob_in_cam: np.ndarray | None = None,
    ) -> None:
        """Write one frame: rgb [H, W, 3] uint8 RGB, depth [H, W] uint16 mm, mask [H, W] bool."""
        if depth_mm.dtype != np.uint16:
            raise TypeError(f"depth must be uint16 millimetres, got {depth_mm.dtype}")
        # Fast PNG compression: the generator writes ~1 MB per frame.
        png = [cv2.IMWRITE_PNG_COMPRESSION, 1]
        cv2.imwrite(str(self.root / "rgb" / f"{frame_id}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), png)
        cv2.imwrite(str(self.root / "depth" / f"{frame_id}.png"), depth_mm, png)
        if mask is not None:
            cv2.imwrite(str(self.root / "masks" / f"{frame_id}.png"), mask.astype(np.uint8) * 255, png)
        if ob_in_cam is not None:
            (self.root / "annotated_poses").mkdir(exist_ok=True)
            np.savetxt(self.root / "annotated_poses" / f"{frame_id}.txt", ob_in_cam, fmt="%.10f")

    def write_true_mask(self, frame_id: str, mask: np.ndarray) -> None:
        """``masks_true/<id>.png``: the exact visible-object mask of a synthetic frame whose ``masks/`` entry
        was jittered like a segmenter's (uint8, 255 = object); evaluation only, the reader ignores it."""
        folder = self.root / "masks_true"
        folder.mkdir(exist_ok=True)
        cv2.imwrite(str(folder / f"{frame_id}.png"), mask.astype(np.uint8) * 255, [cv2.IMWRITE_PNG_COMPRESSION, 1])

    def write_occluder_mask(self, frame_id: str, occluder: np.ndarray) -> None:
        """``masks_occluder/<id>.png``: pixels of an occluder in front of the object (uint8, 255 = occluder)."""
        folder = self.root / "masks_occluder"
        folder.mkdir(exist_ok=True)
        cv2.imwrite(str(folder / f"{frame_id}.png"), occluder.astype(np.uint8) * 255, [cv2.IMWRITE_PNG_COMPRESSION, 1])


def frame_name(index: int) -> str:
    """Zero-padded frame id, e.g. 7 -> '000007'."""
    return f"{index:06d}"
