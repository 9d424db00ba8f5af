"""The run store: one zarr v3 group per run holding the input frames and everything computed from them.

Layout (every per-frame array is chunked one frame per chunk, so results are written as they are
produced and a killed run loses at most the frame in flight):

    run.zarr/
      attrs: schema_version, frame_ids, height, width, source, stages {name: "done"}
      K                       [3, 3] float64
      frames/rgb              [N, H, W, 3] uint8
      frames/depth            [N, H, W] uint16 millimetres
      frames/mask             [N, H, W] uint8 (0/1)
      frames/has_mask         [N] bool    (False: the frame came without a mask)
      frames/occluder         [N, H, W] uint8 (0/1): given occluder masks (``masks_occluder/``; created on first use)
      gt/ob_in_cam            [N, 4, 4] float64 (optional)
      results/ob_in_cam       [N, 4, 4] float64 (NaN until written)
      results/keyframe        [N] bool
      results/appearance_complexity, results/geometric_complexity   [N] float32 (NaN = not measured)
      results/flags           [N] int32 bit field (gtr.results.FLAG_*)
      results/confidence      [N] float32 in [0, 1] (FrameResult.confidence; created on first use)
      results/mask            [N, H, W] uint8: the mask the tracker used (given or propagated)
      results/occluder        [N, H, W] uint8: the occluder in front of the object (created on first use)
      results/timings_ms/<stage>  [N] float32, created on first use
      progress/<stage>        [N] bool: the resume markers, written last for each frame

A frame counts as done for a stage only once its marker is set, after its data; re-opening a
half-finished run reports which frames and stages are done so that work resumes instead of restarting.
"""

from __future__ import annotations

import logging
import os
import shutil
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr
import zarr.codecs

from gtr.errors import GtrError, Problem
from gtr.results import FrameResult

SCHEMA_VERSION = 1
FRAME_STAGES = ("ingest", "track")
REQUIRED_ATTRS = ("schema_version", "frame_ids", "height", "width")


def changed_keys(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested dicts (added and removed keys included)."""
    keys = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            keys += changed_keys(a, b, f"{prefix}{key}.")
        elif a != b:
            keys.append(prefix + key)
    return keys
log = logging.getLogger("gtr")
_FAST = (zarr.codecs.ZstdCodec(level=1),)
VIEW_ARRAYS = ("rgb", "depth", "mask", "ob_in_cam")


def _crc32(values: np.ndarray) -> int:
    return zlib.crc32(np.ascontiguousarray(values).tobytes())


class StoreError(GtrError):
    """The store is missing, of another schema version, or belongs to another sequence."""


class IncompleteStoreError(StoreError):
    """The store's creation was interrupted (its metadata is missing): safe to recreate."""


@dataclass
class RunStatus:
    """What a store holds: frames done per per-frame stage and the whole-run stages finished."""

    n_frames: int
    frames_done: dict[str, int]
    first_missing: dict[str, int | None]
    stages_done: list[str]

    def complete(self, stage: str) -> bool:
        """True when every frame is done for the per-frame ``stage``, or the whole-run ``stage`` is done."""
        if stage in self.first_missing:
            return self.first_missing[stage] is None
        return stage in self.stages_done

    def summary(self) -> str:
        parts = [f"{stage} {count}/{self.n_frames} frames" for stage, count in self.frames_done.items()]
        return ", ".join(parts + [f"{stage} done" for stage in self.stages_done])


class RunStore:
    """Read/write access to one run's zarr group. Create with ``create``, re-open with ``open``."""

    def __init__(self, path: Path, group: zarr.Group):
        self.path = path
        self.group = group

    # ------------------------------------------------------------------------------ lifecycle
    @classmethod
    def create(cls, path: str | Path, frame_ids: list[str], height: int, width: int, K: np.ndarray,
               gt_ob_in_cam: np.ndarray | None = None, source: str = "") -> "RunStore":
        """Create a new, empty store for ``len(frame_ids)`` frames of ``height`` x ``width``.

        Built beside ``path`` and renamed into place when complete, so that a crash while creating it
        never leaves a half-made store that later runs would trust."""
        path = Path(path)
        building = path.with_name(path.name + ".creating")
        shutil.rmtree(building, ignore_errors=True)
        cls._build(building, frame_ids, height, width, K, gt_ob_in_cam, source)
        shutil.rmtree(path, ignore_errors=True)
        os.replace(building, path)
        return cls(path, zarr.open_group(path, mode="r+", zarr_format=3))

    @staticmethod
    def _build(path: Path, frame_ids: list[str], height: int, width: int, K: np.ndarray,
               gt_ob_in_cam: np.ndarray | None, source: str) -> None:
        n = len(frame_ids)
        group = zarr.open_group(path, mode="w", zarr_format=3)
        group.attrs.update({"schema_version": SCHEMA_VERSION, "frame_ids": list(frame_ids),
                            "height": int(height), "width": int(width), "source": str(source), "stages": {}})
        group.create_array("K", data=np.asarray(K, np.float64))
        frames = group.create_group("frames")
        frames.create_array("rgb", shape=(n, height, width, 3), chunks=(1, height, width, 3), dtype="uint8",
                            compressors=_FAST, fill_value=0)
        frames.create_array("depth", shape=(n, height, width), chunks=(1, height, width), dtype="uint16",
                            compressors=_FAST, fill_value=0)
        frames.create_array("mask", shape=(n, height, width), chunks=(1, height, width), dtype="uint8",
                            compressors=_FAST, fill_value=0)
        frames.create_array("has_mask", shape=(n,), chunks=(1,), dtype="bool", fill_value=False)
        if gt_ob_in_cam is not None:
            group.create_group("gt").create_array("ob_in_cam", data=np.asarray(gt_ob_in_cam, np.float64),
                                                  chunks=(1, 4, 4))
        results = group.create_group("results")
        results.create_array("ob_in_cam", shape=(n, 4, 4), chunks=(1, 4, 4), dtype="float64", fill_value=np.nan)
        results.create_array("keyframe", shape=(n,), chunks=(1,), dtype="bool", fill_value=False)
        for name in ("appearance_complexity", "geometric_complexity"):
            results.create_array(name, shape=(n,), chunks=(1,), dtype="float32", fill_value=np.nan)
        results.create_array("flags", shape=(n,), chunks=(1,), dtype="int32", fill_value=0)
        results.create_array("mask", shape=(n, height, width), chunks=(1, height, width), dtype="uint8",
                             compressors=_FAST, fill_value=0)
        results.create_group("timings_ms")
        progress = group.create_group("progress")
        for stage in FRAME_STAGES:
            progress.create_array(stage, shape=(n,), chunks=(1,), dtype="bool", fill_value=False)

    @classmethod
    def open(cls, path: str | Path, mode: str = "r+") -> "RunStore":
        """Open an existing store; raise StoreError if it is missing or of another schema version."""
        path = Path(path)
        if not (path / "zarr.json").is_file():
            raise StoreError([Problem(path, "no run store here (missing zarr.json)")])
        group = zarr.open_group(path, mode=mode, zarr_format=3)
        missing = [name for name in REQUIRED_ATTRS if name not in group.attrs]
        if missing:
            raise IncompleteStoreError([Problem(path, f"incomplete run store (no {', '.join(missing)}: its creation was "
                                            "interrupted); running gtr on this output again recreates it")])
        version = group.attrs.get("schema_version")
        if version != SCHEMA_VERSION:
            raise StoreError([Problem(path, f"store schema version {version} is not the supported "
                                            f"{SCHEMA_VERSION}; re-run into a new output folder")])
        return cls(path, group)

    @classmethod
    def open_or_create(cls, path: str | Path, frame_ids: list[str], height: int, width: int, K: np.ndarray,
                       gt_ob_in_cam: np.ndarray | None = None, source: str = "") -> "RunStore":
        """Re-open a store of the same sequence (to resume), or create it when absent."""
        path = Path(path)
        if not (path / "zarr.json").is_file():
            if path.exists():
                log.warning("%s: not a complete run store (no zarr.json); recreating it", path)
            return cls.create(path, frame_ids, height, width, K, gt_ob_in_cam, source)
        try:
            store = cls.open(path)
        except IncompleteStoreError:
            log.warning("%s: incomplete run store (its creation was interrupted); recreating it", path)
            return cls.create(path, frame_ids, height, width, K, gt_ob_in_cam, source)
        store._restore_progress()
        if store.frame_ids != list(frame_ids) or (store.height, store.width) != (height, width) \
                or not np.allclose(store.K, K):
            raise StoreError([Problem(path, "store holds another sequence (frames, size or K differ); "
                                            "choose a new output folder")])
        return store

    def _restore_progress(self) -> None:
        """Recreate lost per-frame markers (``progress/``) as all unset: those stages are redone."""
        progress = self.group.require_group("progress")
        for stage in FRAME_STAGES:
            if stage not in progress:
                log.warning("%s: the %s markers are missing; redoing that stage", self.path / "progress", stage)
                progress.create_array(stage, shape=(self.n_frames,), chunks=(1,), dtype="bool", fill_value=False)

    # ------------------------------------------------------------------------------ metadata
    @property
    def frame_ids(self) -> list[str]:
        return list(self.group.attrs["frame_ids"])

    @property
    def n_frames(self) -> int:
        return len(self.group.attrs["frame_ids"])

    @property
    def height(self) -> int:
        return int(self.group.attrs["height"])

    @property
    def width(self) -> int:
        return int(self.group.attrs["width"])

    @property
    def K(self) -> np.ndarray:
        return np.asarray(self.group["K"][...])

    @property
    def source(self) -> str:
        return str(self.group.attrs.get("source", ""))

    def gt_poses(self) -> np.ndarray | None:
        """[N, 4, 4] GT ob_in_cam, or None."""
        return np.asarray(self.group["gt/ob_in_cam"][...]) if "gt" in self.group else None

    # ------------------------------------------------------------------------------ frames
    def write_frame(self, index: int, rgb: np.ndarray, depth_mm: np.ndarray, mask: np.ndarray | None,
                    occluder: np.ndarray | None = None) -> None:
        """Store one input frame (and its occluder mask, if given), then set its ``ingest`` marker."""
        frames = self.group["frames"]
        frames["rgb"][index] = rgb
        frames["depth"][index] = depth_mm
        if mask is not None:
            frames["mask"][index] = mask.astype(np.uint8)
        frames["has_mask"][index] = mask is not None
        if occluder is not None:
            self._per_frame_mask(frames, "occluder")[index] = occluder.astype(np.uint8)
        self.mark_frame_done("ingest", index)

    def _per_frame_mask(self, group, name: str):
        """``group/name`` [N, H, W] uint8, created (all zero) on first use."""
        if name not in group:
            group.create_array(name, shape=(self.n_frames, self.height, self.width), chunks=(1, self.height, self.width),
                               dtype="uint8", compressors=_FAST, fill_value=0)
        return group[name]

    def occluder(self, index: int) -> np.ndarray | None:
        """[H, W] bool given occluder mask, or None where the input had none."""
        frames = self.group["frames"]
        if "occluder" not in frames:
            return None
        occluder = np.asarray(frames["occluder"][index]).astype(bool)
        return occluder if occluder.any() else None

    def rgb(self, index: int) -> np.ndarray:
        """[H, W, 3] uint8 RGB."""
        return np.asarray(self.group["frames/rgb"][index])

    def depth_m(self, index: int) -> np.ndarray:
        """[H, W] float32 metres (0 = invalid)."""
        return np.asarray(self.group["frames/depth"][index]).astype(np.float32) / 1000.0

    def mask(self, index: int) -> np.ndarray | None:
        """[H, W] bool, or None where the input frame had no mask."""
        if not bool(self.group["frames/has_mask"][index]):
            return None
        return np.asarray(self.group["frames/mask"][index]).astype(bool)

    # ------------------------------------------------------------------------------ results
    def write_result(self, index: int, result: FrameResult) -> None:
        """Store one frame's tracking result, then set its ``track`` marker."""
        results = self.group["results"]
        results["ob_in_cam"][index] = np.asarray(result.ob_in_cam, np.float64)
        results["keyframe"][index] = bool(result.keyframe)
        results["appearance_complexity"][index] = result.appearance_complexity
        results["geometric_complexity"][index] = result.geometric_complexity
        results["flags"][index] = int(result.flags)
        if "confidence" not in results:  # stores written before confidence existed get it on first use
            results.create_array("confidence", shape=(self.n_frames,), chunks=(1,), dtype="float32", fill_value=np.nan)
        results["confidence"][index] = result.confidence
        if result.mask is not None:
            results["mask"][index] = result.mask.astype(np.uint8)
        if result.occluder is not None and (result.occluder.any() or "occluder" in results):
            self._per_frame_mask(results, "occluder")[index] = result.occluder.astype(np.uint8)
        timings = results["timings_ms"]
        for stage, value in result.timings_ms.items():
            if stage not in timings:
                timings.create_array(stage, shape=(self.n_frames,), chunks=(1,), dtype="float32", fill_value=np.nan)
            timings[stage][index] = value
        self.mark_frame_done("track", index)

    def result(self, index: int) -> FrameResult | None:
        """The stored result of frame ``index``, or None if it is not done."""
        if not bool(self.group["progress/track"][index]):
            return None
        results = self.group["results"]
        timings = results["timings_ms"]
        return FrameResult(
            ob_in_cam=np.asarray(results["ob_in_cam"][index]),
            keyframe=bool(results["keyframe"][index]),
            appearance_complexity=float(results["appearance_complexity"][index]),
            geometric_complexity=float(results["geometric_complexity"][index]),
            flags=int(results["flags"][index]),
            confidence=float(results["confidence"][index]) if "confidence" in results else float("nan"),
            timings_ms={name: float(timings[name][index]) for name, _ in timings.arrays()},
            mask=np.asarray(results["mask"][index]).astype(bool),
            occluder=np.asarray(results["occluder"][index]).astype(bool) if "occluder" in results else None,
        )

    def mask_and_pose(self, index: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(mask [H, W] bool, ob_in_cam 4x4) the tracker used and found for frame ``index``, or None if it is
        not done: two reads where :meth:`result` makes one per stored field and timing."""
        if not bool(self.group["progress/track"][index]):
            return None
        results = self.group["results"]
        return np.asarray(results["mask"][index]).astype(bool), np.asarray(results["ob_in_cam"][index])

    def poses(self) -> np.ndarray:
        """[N, 4, 4] stored ob_in_cam (NaN where not yet tracked)."""
        return np.asarray(self.group["results/ob_in_cam"][...])

    # ------------------------------------------------------------------------------ virtual views
    def write_views(self, views: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], K: np.ndarray) -> None:
        """Store rendered RGB-D views ``(rgb uint8 [h,w,3], depth m [h,w], mask [h,w], ob_in_cam 4x4)``
        (replacing earlier ones); the ``views`` group is complete once its ``count`` attribute is set."""
        if "views" in self.group:
            del self.group["views"]
        views_group = self.group.create_group("views")
        n = len(views)
        h, w = views[0][1].shape if n else (0, 0)
        views_group.create_array("K", data=np.asarray(K, np.float64))
        arrays = {"rgb": (np.stack([v[0] for v in views]).astype(np.uint8), (1, h, w, 3)),
                  "depth": (np.stack([v[1] for v in views]).astype(np.float32), (1, h, w)),
                  "mask": (np.stack([v[2] for v in views]).astype(np.uint8), (1, h, w)),
                  "ob_in_cam": (np.stack([v[3] for v in views]).astype(np.float64), None)}
        for name, (values, chunks) in arrays.items():
            if chunks is None:
                views_group.create_array(name, data=values)
            else:
                views_group.create_array(name, data=values, chunks=chunks, compressors=_FAST)
        views_group.attrs["crc32"] = {name: _crc32(values) for name, (values, _) in arrays.items()}  # of what was written
        views_group.attrs["count"] = n  # written last: a half-written group has no count

    def views(self) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], np.ndarray] | None:
        """The stored virtual views and their K, or None when none were completely written."""
        if "views" not in self.group or "count" not in self.group["views"].attrs:
            return None
        g = self.group["views"]
        rgb, depth, mask, poses = arrays = [np.asarray(g[name][...]) for name in VIEW_ARRAYS]
        recorded = dict(g.attrs.get("crc32", {}))  # stores from before the checksums have none
        for name, values in zip(VIEW_ARRAYS, arrays):
            if name in recorded and _crc32(values) != recorded[name]:  # e.g. a lost chunk reads back as zeros
                raise StoreError([Problem(self.path / "views" / name, "holds other data than was written "
                                                                      "(a chunk was lost or changed)")])
        return [(rgb[i], depth[i], mask[i].astype(bool), poses[i]) for i in range(len(poses))], np.asarray(g["K"][...])

    def keyframe_flags(self) -> np.ndarray:
        """[N] bool keyframe flags."""
        return np.asarray(self.group["results/keyframe"][...]).astype(bool)

    def rewrite_poses(self, upto: int, poses: np.ndarray) -> None:
        """Overwrite the stored poses of frames 0..upto (after a loop closure), all at once."""
        self.group["results/ob_in_cam"][: upto + 1] = np.asarray(poses, np.float64)

    def keyframes(self) -> np.ndarray:
        """Indices of frames flagged as keyframes."""
        return np.flatnonzero(np.asarray(self.group["results/keyframe"][...]))

    # ------------------------------------------------------------------------------ progress
    def verify_frames(self) -> list[int]:
        """Decode every ingested frame's chunks; a frame whose chunk fails (truncated, corrupt) loses its
        ``ingest`` marker, with one warning line naming the array and the frame, so that it is ingested
        again. Returns those frames."""
        frames = self.group["frames"]
        return self._verify("ingest", frames, tuple(name for name in ("rgb", "depth", "mask", "has_mask", "occluder")
                                                    if name in frames), "ingesting")

    def verify_track_markers(self) -> list[int]:
        """Unset the ``track`` markers of frames whose results cannot be decoded or whose stored pose reads
        back non-finite (its chunk was lost): the marker claims data that is not there. Returns those
        frames; tracking resumes at the first."""
        results = self.group["results"]
        return self._verify("track", results, tuple(name for name in ("ob_in_cam", "keyframe", "flags", "mask",
                                                                      "appearance_complexity", "geometric_complexity",
                                                                      "confidence", "occluder") if name in results),
                            "re-tracking", check_pose=True)

    def _verify(self, stage: str, group, names: tuple[str, ...], redo: str, check_pose: bool = False) -> list[int]:
        """Unset ``stage``'s marker of each done frame whose ``names`` arrays in ``group`` fail to decode (or,
        ``check_pose``, whose ``ob_in_cam`` is not finite); one warning line per frame."""
        bad = []
        for index in np.flatnonzero(self.frames_done(stage)):
            index = int(index)
            problem = None
            for name in names:
                try:
                    value = group[name][index]
                except Exception as error:  # noqa: BLE001 - any codec failure means the chunk is unusable
                    problem = (name, f"cannot be decoded ({type(error).__name__})")
                    break
                if check_pose and name == "ob_in_cam" and not np.all(np.isfinite(value)):
                    problem = (name, "has no pose")
                    break
            if problem:
                log.warning("%s: frame %s %s; %s it", self.path / group.path / problem[0], self.frame_ids[index],
                            problem[1], redo)
                self.group["progress"][stage][index] = False
                bad.append(index)
        return bad

    def mark_frame_done(self, stage: str, index: int) -> None:
        self.group["progress"][stage][index] = True

    def frames_done(self, stage: str) -> np.ndarray:
        """[N] bool resume markers of a per-frame stage."""
        return np.asarray(self.group["progress"][stage][...])

    def first_missing(self, stage: str) -> int | None:
        """First frame whose ``stage`` marker is unset, or None when every frame is done."""
        missing = np.flatnonzero(~self.frames_done(stage))
        return int(missing[0]) if missing.size else None

    def mark_stage_done(self, stage: str, info: dict | None = None) -> None:
        """Record that a whole-run stage (e.g. ``recon``) finished."""
        stages = dict(self.group.attrs.get("stages", {}))
        stages[stage] = info or {}
        self.group.attrs["stages"] = stages

    def fingerprint(self, stage: str) -> dict | None:
        """The settings / input fingerprint ``stage`` last ran with (None: not recorded)."""
        return dict(self.group.attrs.get("fingerprints", {})).get(stage)

    def fingerprints(self) -> dict[str, dict]:
        """Every recorded stage fingerprint (stage -> the settings or input files it last ran with)."""
        return {k: dict(v) for k, v in dict(self.group.attrs.get("fingerprints", {})).items()}

    def stage_info(self) -> dict[str, dict]:
        """The finished whole-run stages and what each recorded when it was marked done."""
        return {k: dict(v) if isinstance(v, dict) else {"value": v}
                for k, v in dict(self.group.attrs.get("stages", {})).items()}

    def set_fingerprint(self, stage: str, value: dict) -> None:
        fingerprints = dict(self.group.attrs.get("fingerprints", {}))
        fingerprints[stage] = value
        self.group.attrs["fingerprints"] = fingerprints

    def invalidate(self, stage: str) -> None:
        """Forget ``stage`` and everything after it: the per-frame markers of that stage and the later ones
        (ingest → track) and every whole-run stage (they all come after tracking)."""
        for later in FRAME_STAGES[FRAME_STAGES.index(stage):] if stage in FRAME_STAGES else ():
            self.group["progress"][later][...] = False
        self.forget_stages(list(self.group.attrs.get("stages", {})))

    def forget_stages(self, stages: list[str]) -> None:
        """Unmark whole-run stages whose inputs changed (e.g. the poses), so that they run again."""
        kept = {k: v for k, v in dict(self.group.attrs.get("stages", {})).items() if k not in stages}
        self.group.attrs["stages"] = kept

    def stage_done(self, stage: str) -> bool:
        return stage in self.group.attrs.get("stages", {})

    def status(self) -> RunStatus:
        """Frames done and first missing frame per per-frame stage, and the finished whole-run stages."""
        counts = {stage: int(self.frames_done(stage).sum()) for stage in FRAME_STAGES}
        first = {stage: self.first_missing(stage) for stage in FRAME_STAGES}
        return RunStatus(self.n_frames, counts, first, sorted(self.group.attrs.get("stages", {})))
