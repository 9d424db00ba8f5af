"""The online tracking actor: streams frames from the run store into ``OnlineTracker`` and writes each
result back as it is produced; a killed run resumes from the store and ends with the same poses."""

from __future__ import annotations

import dataclasses
import json
import logging
import time

import numpy as np
from tqdm import tqdm

from gtr.pgo.loop import reexpress_poses
from gtr.pgo.spin import optimise_spin_over, spin_unmeasured, spin_view
from gtr.results import (FLAG_ABSENT, FLAG_COAST_STOPPED, FLAG_LOST, FLAG_SPIN_BLIND,
                         FLAG_SPIN_SCANNED)
from gtr.tracking.tracker import OnlineTracker, TrackerConfig
from storage.store import RunStore, changed_keys

log = logging.getLogger("gtr")


def tracker_config(tracker: dict, refine: dict, pgo: dict | None = None, spin: dict | None = None) -> TrackerConfig:
    """A TrackerConfig from the ``tracker``, ``refine``, ``pgo`` and ``spin`` config groups."""
    return TrackerConfig(**{**tracker, **refine, **({"pgo": pgo} if pgo is not None else {}),
                            **({"spin": spin} if spin is not None else {})})


class TrackingActor:
    """Plain class; launched as ``ray.remote(**cfg.ray.actor)(TrackingActor).remote(...)``."""

    def __init__(self, store_path: str, config: dict):
        self.store_path = store_path
        self.config = TrackerConfig(**config)

    def run(self, progress: bool = True) -> dict:
        """Track every frame not yet tracked, then (``pgo.offline``) close the loops over the stored
        keyframes once; returns ``{"tracked": n, "resumed_at": i or None, "offline_pgo": info or None}``
        (info: what :func:`offline_pgo_stage` returns)."""
        store = RunStore.open(self.store_path)
        settings = json.loads(json.dumps(dataclasses.asdict(self.config), default=str))
        settings["pgo"].pop("offline", None)  # the offline passes run after tracking: they re-track nothing
        settings.pop("spin", None)
        before = store.fingerprint("track")
        if before is not None and before != settings:
            keys = changed_keys(before, settings)
            log.warning("tracking settings changed since the last run (%s): re-tracking every frame",
                        ", ".join(keys[:6]) + (f" and {len(keys) - 6} more" if len(keys) > 6 else ""))
            store.invalidate("track")
        store.set_fingerprint("track", settings)
        store.verify_track_markers()
        start = store.first_missing("track")
        summary = {"tracked": 0, "resumed_at": None, "offline_pgo": None}
        if start is not None:
            tracker = OnlineTracker(store.K, self.config)
            if start > 0:
                restore_from_store(tracker, store, start)
            for index in tqdm(range(start, store.n_frames), desc="track", disable=not progress, leave=False):
                result = tracker.step(store.rgb(index), store.depth_m(index), store.mask(index), index=index,
                                      occluder=store.occluder(index))
                store.write_result(index, result)
                if result.corrected_keyframes:  # a loop closed: re-express every earlier frame
                    _apply_corrections(store, index, result.corrected_keyframes)
            corrected = tracker.finish()  # a loop still waiting for its nearest keyframe closes now
            if corrected:
                _apply_corrections(store, store.n_frames - 1, corrected)
            summary.update(tracked=store.n_frames - start, resumed_at=start if start > 0 else None)
        if self.config.pgo.offline and not store.stage_done(OFFLINE_PGO_STAGE):
            summary["offline_pgo"] = offline_pgo_stage(store, self.config)
        summary["spin_graph"] = None
        if self.config.spin.enabled and not store.stage_done(SPIN_GRAPH_STAGE):
            summary["spin_graph"] = correct_spin_offline(store, self.config)
        return summary


OFFLINE_PGO_STAGE = "pgo_offline"
SPIN_GRAPH_STAGE = "spin_graph"


def correct_spin_offline(store: RunStore, config: TrackerConfig) -> dict:
    """The spin graph (``spin=on``, :mod:`gtr.pgo.spin`) over the stored keyframes: rewrite every frame
    relative to its corrected keyframe, unmark the reconstruction stages built from the old poses, and mark
    the stage done; returns ``{"keyframes_moved", "max_correction_deg", "measured", "pairs", "coverage",
    "near_agreement", "declined", "axes_aligned", "strips", "seconds"}`` (``declined``: why the spin was not
    corrected, "" when it was; ``axes_aligned``: keyframes turned onto their own surface's axis, moved even
    then; ``strips``: what the pairs were measured on — "print", "shape" where the print strips declined,
    "band-passed print" where both did)."""
    start = time.perf_counter()
    results = [store.result(i) for i in range(store.n_frames)]
    keyframes = [i for i in range(store.n_frames) if results[i].keyframe]
    found = optimise_spin_over(
        keyframes, [spin_unmeasured(results[i].flags, config.spin) for i in keyframes],
        lambda i, low: spin_view(i, store.rgb(i), store.depth_m(i), results[i].mask, results[i].ob_in_cam, low),
        store.K, config.spin)
    if found.poses:
        _move_keyframes(store, found.poses, keep=(OFFLINE_PGO_STAGE, SPIN_GRAPH_STAGE))
    info = {"keyframes_moved": len(found.poses), "max_correction_deg": round(found.max_correction_deg, 2),
            "measured": found.measured, "pairs": found.pairs, "coverage": round(found.coverage, 2),
            "near_agreement": round(found.near_agreement, 3), "declined": found.declined,
            "axes_aligned": found.axes_aligned, "strips": found.strips,
            "seconds": round(time.perf_counter() - start, 3)}
    store.mark_stage_done(SPIN_GRAPH_STAGE, info)
    return info


def offline_pgo_stage(store: RunStore, config: TrackerConfig) -> dict:
    """Replay the stored keyframes through loop closure and the pose graph (``pgo.offline``), rewrite
    every frame's pose relative to its corrected keyframe, and mark the stage done; returns
    ``{"closures": loops closed (a closing edge may still fail verification), "keyframes_moved": n,
    "seconds": s}``. The poses are rewritten before the mark, so a run killed in between replays again
    on the corrected poses (their loop discrepancy is then ~0: the second pass moves them little)."""
    start = time.perf_counter()
    results = [store.result(i) for i in range(store.n_frames)]
    keyframes = [(i, store.rgb(i), store.depth_m(i), results[i].mask, results[i].ob_in_cam)
                 for i in range(store.n_frames) if results[i].keyframe]
    replay = OnlineTracker(store.K, config)
    corrected = replay.close_loops_offline(keyframes)
    if corrected:  # the spin graph, if it ran, is redone on the closed loop
        _move_keyframes(store, corrected, keep=(OFFLINE_PGO_STAGE,))
    info = {"closures": replay.loop.closures, "keyframes_moved": len(corrected),
            "seconds": round(time.perf_counter() - start, 3)}
    store.mark_stage_done(OFFLINE_PGO_STAGE, info)
    return info


def _move_keyframes(store: RunStore, corrected: dict[int, np.ndarray], keep: tuple[str, ...]) -> None:
    """An offline pass moved keyframes: re-express every frame on its corrected keyframe, and unmark the
    whole-run stages built from the old poses (all but ``keep``)."""
    _apply_corrections(store, store.n_frames - 1, corrected)
    store.forget_stages([s for s in store.status().stages_done if s not in keep])


def _apply_corrections(store: RunStore, upto: int, corrected: dict[int, np.ndarray]) -> None:
    """Re-express the stored poses of frames 0..upto after a loop closure corrected their keyframes."""
    store.rewrite_poses(upto, reexpress_poses(store.poses()[:upto + 1], store.keyframe_flags()[:upto + 1],
                                              corrected))


def restore_from_store(tracker: OnlineTracker, store: RunStore, start: int) -> None:
    """Rebuild the tracker's state as it was before frame ``start`` (frames < start are done)."""
    done = store.frames_done("track")
    if not done[:start].all():
        raise RuntimeError(f"{store.path}: frames before {start} are not all tracked; cannot resume")
    results = [store.result(i) for i in range(start)]
    keyframes = [i for i in range(start) if results[i].keyframe]
    last = keyframes[-1]
    streak = 0  # lost frames ending at the last keyframe: their coasting velocity comes from the poses before
    while streak <= last and results[last - streak].flags & FLAG_LOST:
        streak += 1
    scanned = next((back for back in range(streak - 1) if results[last - back].flags & FLAG_SPIN_SCANNED), None)
    first = max(last + 1 - streak - tracker.history_length, 0)
    absent = [i for i in range(first, last + 1) if results[i].flags & FLAG_ABSENT]
    if absent:  # the history restarted when the object came back
        first = absent[-1] + 1
    tracker.restore([(i, store.rgb(i), store.depth_m(i), results[i].mask, results[i].ob_in_cam) for i in keyframes],
                    [results[i].ob_in_cam for i in range(first, last + 1)], lost_streak=streak,
                    coast_stopped=bool(results[last].flags & FLAG_COAST_STOPPED),
                    spin_blind=bool(results[last].flags & FLAG_SPIN_BLIND), scanned_in_streak=scanned)
    for index in range(last + 1, start):  # replay the frames since the last keyframe
        replayed = tracker.step(store.rgb(index), store.depth_m(index), store.mask(index), index=index,
                                occluder=store.occluder(index))
        drift = np.abs(replayed.ob_in_cam - results[index].ob_in_cam).max()
        if drift > 1e-6:
            log.warning("resume: frame %d replays %.2e away from its stored pose", index, drift)
    log.info("resumed tracking at frame %d (%d keyframes restored)", start, len(keyframes))
