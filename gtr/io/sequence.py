"""Reader for the BundleSDF / YCBInEOAT / FoundationPose sequence layout (README "Input: a sequence folder").

    seq/rgb/<id>.png|jpg        8-bit RGB
    seq/depth/<id>.png          uint16 millimetres, 0 = invalid
    seq/masks/<id>.png          uint8, >0 = object (frame 0 required)
    seq/masks_occluder/<id>.png optional uint8, >0 = an occluder in front of the object (a hand, a gripper)
    seq/cam_K.txt               3x3 intrinsics
    seq/annotated_poses/<id>.txt  optional GT ob_in_cam 4x4
    seq/gt_mesh.ply             optional GT mesh (GT object frame; .obj, .stl, .off, .glb too, textured or not)

``open_sequence`` validates everything once, up front, and raises a ``SequenceError`` listing one
problem per line; plausible-but-suspicious inputs (depth that looks like metres or 1/10 mm) become
``warnings`` instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from gtr.errors import Problem, SequenceError

RGB_SUFFIXES = (".png", ".jpg", ".jpeg")
GT_MESH_FORMATS = ("ply", "obj", "stl", "off", "glb")  # gt_mesh.<ext>, the first found
DEPTH_SCALE_MM = 1000.0  # millimetres per metre (the store and the writer keep uint16 mm)
DEPTH_UNIT_M = 0.001     # metres per depth PNG unit unless told otherwise (RealSense, Azure, Orbbec: 1 mm)
PLAUSIBLE_DEPTH_UNIT_M = (1e-5, 0.01)  # 0.01 mm .. 1 cm per unit
# A median valid depth outside this range (in stored units) suggests wrong units:
# below it the file is probably in metres or centimetres, above it probably in 1/10 mm.
PLAUSIBLE_MEDIAN_MM = (100.0, 8000.0)


@dataclass
class Sequence:
    """A validated input sequence. Images are read lazily, frame by frame."""

    root: Path
    frame_ids: list[str]
    K: np.ndarray  # [3, 3] float64
    height: int
    width: int
    rgb_paths: list[Path]
    depth_paths: list[Path]
    mask_paths: list[Path | None]
    gt_pose_paths: list[Path | None]
    gt_mesh_path: Path | None
    warnings: list[Problem] = field(default_factory=list)
    occluder_paths: list[Path | None] = field(default_factory=list)
    depth_scale_m: float = DEPTH_UNIT_M  # metres per depth PNG unit (1 mm; TUM: 1/5000 m)

    def __len__(self) -> int:
        return len(self.frame_ids)

    def rgb(self, index: int) -> np.ndarray:
        """[H, W, 3] uint8 RGB."""
        image = cv2.imread(str(self.rgb_paths[index]), cv2.IMREAD_COLOR)
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

    def depth_mm(self, index: int) -> np.ndarray:
        """[H, W] uint16 millimetres (the PNG's units times ``depth_scale_m``, rounded), 0 = invalid."""
        raw = self._depth_png(index)
        if self.depth_scale_m == DEPTH_UNIT_M:
            return raw
        return np.clip(np.round(raw * (self.depth_scale_m * DEPTH_SCALE_MM)), 0, 65535).astype(np.uint16)

    def depth_m(self, index: int) -> np.ndarray:
        """[H, W] float32 metres, 0 = invalid."""
        raw = self._depth_png(index).astype(np.float32)
        return raw / DEPTH_SCALE_MM if self.depth_scale_m == DEPTH_UNIT_M else raw * np.float32(self.depth_scale_m)

    def _depth_png(self, index: int) -> np.ndarray:
        """The depth PNG as stored (uint16, the input's units)."""
        return cv2.imread(str(self.depth_paths[index]), cv2.IMREAD_UNCHANGED)

    def mask(self, index: int) -> np.ndarray | None:
        """[H, W] bool object mask, or None where the frame has no mask file."""
        path = self.mask_paths[index]
        return _read_mask(path) if path is not None else None

    def occluder(self, index: int) -> np.ndarray | None:
        """[H, W] bool occluder mask (``masks_occluder/``), or None where the frame has none."""
        path = self.occluder_paths[index] if index < len(self.occluder_paths) else None
        return _read_mask(path) if path is not None else None

    @property
    def has_gt_poses(self) -> bool:
        return all(p is not None for p in self.gt_pose_paths)

    def gt_pose(self, index: int) -> np.ndarray | None:
        path = self.gt_pose_paths[index]
        return None if path is None else np.loadtxt(path).reshape(4, 4)

    def gt_poses(self) -> np.ndarray | None:
        """[N, 4, 4] GT ob_in_cam when every frame has one, else None."""
        if not self.has_gt_poses:
            return None
        return np.stack([self.gt_pose(i) for i in range(len(self))])


def _read_image(path: Path, problems: list[Problem]) -> np.ndarray | None:
    """Decode an image with its stored bit depth; report unreadable files."""
    try:
        size = path.stat().st_size
    except OSError as exc:
        problems.append(Problem(path, f"cannot be read ({exc.strerror})"))
        return None
    if size == 0:
        problems.append(Problem(path, "is an empty file"))
        return None
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        with open(path, "rb") as handle:
            head = handle.read(8)
            handle.seek(max(0, size - 12))
            tail = handle.read()
        if head == b"\x89PNG\r\n\x1a\n" and b"IEND" not in tail:
            problems.append(Problem(path, "is a truncated PNG (no IEND chunk); re-export the frame"))
        else:
            problems.append(Problem(path, "cannot be decoded as an image (unreadable or corrupt)"))
    return image


def read_intrinsics(path: Path) -> np.ndarray:
    """Parse ``cam_K.txt``; raise SequenceError if it is not a finite 3x3 matrix with fx, fy > 0."""
    if not path.is_file():
        raise SequenceError([Problem(path, "missing camera intrinsics file (expected a 3x3 matrix)")])
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except ValueError:
        raise SequenceError([Problem(path, "camera intrinsics contain a non-numeric value")]) from None
    if values.size != 9:
        raise SequenceError([Problem(path, f"camera intrinsics must be 3x3 (9 numbers), got {values.size}")])
    K = values.reshape(3, 3)
    if not np.all(np.isfinite(K)):
        raise SequenceError([Problem(path, "camera intrinsics contain a non-finite value (nan or inf)")])
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise SequenceError([Problem(path, "camera intrinsics must have fx, fy > 0 and last row 0 0 1")])
    return K


def implausible_intrinsics(K: np.ndarray, width: int, height: int) -> str | None:
    """Why ``K`` cannot belong to a ``width`` x ``height`` camera, or None. Focal lengths outside
    0.1–20 image widths (fields of view from about 3° to 157°) or a principal point outside the image
    are a unit or format mistake, not a lens."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    for name, focal in (("fx", fx), ("fy", fy)):
        if not 0.1 * width <= focal <= 20.0 * width:
            return (f"implausible focal length {name} = {focal:g} px for a {width}x{height} image "
                    f"(expected {0.1 * width:g}–{20.0 * width:g})")
    if not (0 <= cx <= width and 0 <= cy <= height):
        return f"principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} image"
    return None


def _stems(folder: Path, suffixes: tuple[str, ...]) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.iterdir()) if p.suffix.lower() in suffixes and p.is_file()}


def open_sequence(root: str | Path, check_images: bool = True, depth_scale_m: float = DEPTH_UNIT_M,
                  first_mask_required: bool = True) -> Sequence:
    """Validate a sequence folder and return a lazily-reading ``Sequence``.

    With ``check_images`` every image is decoded once to catch corrupt files and size mismatches;
    all problems are collected and raised together as one ``SequenceError``. ``depth_scale_m``: metres
    per depth PNG unit (0.001 = millimetres; TUM RGB-D: 0.0002). ``first_mask_required`` false (the first
    mask comes from a prompt): ``masks/`` and frame 0's mask may be missing.
    """
    root = Path(root)
    if not root.is_dir():
        raise SequenceError([Problem(root, "sequence folder does not exist")])
    low, high = PLAUSIBLE_DEPTH_UNIT_M
    if not (np.isfinite(depth_scale_m) and low <= depth_scale_m <= high):
        raise SequenceError([Problem(root / "depth", f"depth_scale {depth_scale_m!r} m per unit is implausible "
                                                     f"(expected {low:g}..{high:g}; 0.001 = millimetres)")])
    problems: list[Problem] = []
    warnings: list[Problem] = []
    for sub in ("rgb", "depth", "masks") if first_mask_required else ("rgb", "depth"):
        if not (root / sub).is_dir():
            problems.append(Problem(root / sub, "missing folder"))
    if problems:
        raise SequenceError(problems)

    rgb = _stems(root / "rgb", RGB_SUFFIXES)
    depth = _stems(root / "depth", (".png",))
    masks = _stems(root / "masks", (".png", ".jpg")) if (root / "masks").is_dir() else {}
    if not rgb:
        raise SequenceError([Problem(root / "rgb", "contains no .png or .jpg frame")])
    frame_ids = sorted(rgb)
    for fid in frame_ids:
        if fid not in depth:
            problems.append(Problem(rgb[fid], f"has no depth image (expected depth/{fid}.png)"))
    K = None
    try:
        K = read_intrinsics(root / "cam_K.txt")
    except SequenceError as exc:
        problems.extend(exc.problems)
    first = frame_ids[0]
    if first not in masks and first_mask_required:
        problems.append(Problem(root / "masks" / f"{first}.png", "missing first-frame mask (frame 0 needs one)"))

    height = width = 0
    occluders = _stems(root / "masks_occluder", (".png", ".jpg")) if (root / "masks_occluder").is_dir() else {}
    occluders = {f: path for f, path in occluders.items() if f in rgb}
    if check_images and not problems:
        height, width, image_problems, warnings = _check_images(frame_ids, rgb, depth, masks, depth_scale_m)
        problems.extend(image_problems)
        if not problems:
            _check_occluders(occluders, height, width, problems)
    if problems:
        raise SequenceError(problems)
    if not check_images:
        probe = cv2.imread(str(depth[first]), cv2.IMREAD_UNCHANGED)
        height, width = probe.shape[:2]
    problem = implausible_intrinsics(K, width, height)
    if problem:
        raise SequenceError([Problem(root / "cam_K.txt", problem)])

    poses_dir = root / "annotated_poses"
    gt_pose_paths: list[Path | None] = [None] * len(frame_ids)
    if poses_dir.is_dir():
        for i, fid in enumerate(frame_ids):
            path = poses_dir / f"{fid}.txt"
            if path.is_file():
                gt_pose_paths[i] = path
                _check_pose_file(path, problems)
    if problems:
        raise SequenceError(problems)
    mesh = next((root / f"gt_mesh.{ext}" for ext in GT_MESH_FORMATS if (root / f"gt_mesh.{ext}").is_file()),
                root / "gt_mesh.ply")
    return Sequence(
        root=root,
        frame_ids=frame_ids,
        K=K,
        height=height,
        width=width,
        rgb_paths=[rgb[f] for f in frame_ids],
        depth_paths=[depth[f] for f in frame_ids],
        mask_paths=[masks.get(f) for f in frame_ids],
        gt_pose_paths=gt_pose_paths,
        gt_mesh_path=mesh if mesh.is_file() else None,
        warnings=warnings,
        occluder_paths=[occluders.get(f) for f in frame_ids],
        depth_scale_m=float(depth_scale_m),
    )


def _read_mask(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image.ndim == 3:
        image = image.max(axis=2)
    return image > 0


def _check_occluders(occluders: dict[str, Path], height: int, width: int, problems: list[Problem]) -> None:
    for path in occluders.values():
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            problems.append(Problem(path, "cannot be read as an image"))
        elif image.shape[:2] != (height, width):
            problems.append(Problem(path, f"occluder mask size {image.shape[1]}x{image.shape[0]} does not match "
                                          f"the frames' {width}x{height}"))


def _check_pose_file(path: Path, problems: list[Problem]) -> None:
    from gtr.geometry import is_rigid

    try:
        pose = np.loadtxt(path)
    except ValueError:
        problems.append(Problem(path, "pose file contains a non-numeric value"))
        return
    if pose.size != 16:
        problems.append(Problem(path, f"pose must be a 4x4 matrix (16 numbers), got {pose.size}"))
    elif not is_rigid(pose.reshape(4, 4), atol=1e-4):
        problems.append(Problem(path, "pose is not a finite rigid 4x4 transform"))


def _check_images(
    frame_ids: list[str], rgb: dict[str, Path], depth: dict[str, Path], masks: dict[str, Path],
    depth_scale_m: float = DEPTH_UNIT_M,
) -> tuple[int, int, list[Problem], list[Problem]]:
    problems: list[Problem] = []
    medians: list[float] = []
    size: tuple[int, int] | None = None
    size_source: Path | None = None
    for index, fid in enumerate(frame_ids):
        color = _read_image(rgb[fid], problems)
        if color is not None:
            if color.dtype != np.uint8:
                problems.append(Problem(rgb[fid], f"RGB must be 8-bit, got {color.dtype}"))
            if size is None:
                size, size_source = color.shape[:2], rgb[fid]
            elif color.shape[:2] != size:
                problems.append(
                    Problem(rgb[fid], f"size {color.shape[1]}x{color.shape[0]} differs from "
                            f"{size[1]}x{size[0]} of {size_source.name}")
                )
        dep = _read_image(depth[fid], problems)
        if dep is not None:
            if dep.ndim != 2 or dep.dtype != np.uint16:
                kind = f"{dep.dtype} with {1 if dep.ndim == 2 else dep.shape[2]} channel(s)"
                problems.append(Problem(depth[fid], f"depth must be single-channel 16-bit (uint16 mm), got {kind}"))
            elif color is not None and dep.shape[:2] != color.shape[:2]:
                problems.append(
                    Problem(depth[fid], f"depth size {dep.shape[1]}x{dep.shape[0]} does not match "
                            f"rgb size {color.shape[1]}x{color.shape[0]}")
                )
            else:
                valid = dep[dep > 0]
                if valid.size:
                    medians.append(float(np.median(valid)) * depth_scale_m * DEPTH_SCALE_MM)  # in mm
        if fid in masks:
            mask = _read_image(masks[fid], problems)
            if mask is not None:
                if color is not None and mask.shape[:2] != color.shape[:2]:
                    problems.append(
                        Problem(masks[fid], f"mask size {mask.shape[1]}x{mask.shape[0]} does not match "
                                f"rgb size {color.shape[1]}x{color.shape[0]}")
                    )
                elif index == 0 and not np.any(mask > 0):
                    problems.append(Problem(masks[fid], "first-frame mask is empty (no pixel > 0)"))
                elif index == 0 and dep is not None and dep.shape == mask.shape[:2]:
                    inside = mask.max(axis=2) if mask.ndim == 3 else mask
                    if not np.any(dep[inside > 0] > 0):
                        problems.append(Problem(masks[fid], "first-frame mask has no pixel with valid depth"))
    warnings: list[Problem] = []
    if medians:
        median = float(np.median(medians))
        low, high = PLAUSIBLE_MEDIAN_MM
        scale = "" if depth_scale_m == DEPTH_UNIT_M else f" with depth_scale={depth_scale_m:g}"
        if median < low:
            warnings.append(Problem(depth[frame_ids[0]].parent, f"median depth {median:.0f} mm{scale} looks like "
                                    "metres or centimetres, not millimetres (expected uint16 mm, or set "
                                    "depth_scale)"))
        elif median > high:
            warnings.append(Problem(depth[frame_ids[0]].parent, f"median depth {median:.0f} mm{scale} is over "
                                    f"{high / 1000:.0f} m; it looks like finer units than millimetres (TUM: "
                                    "depth_scale=0.0002)"))
    height, width = size if size else (0, 0)
    return height, width, problems, warnings
