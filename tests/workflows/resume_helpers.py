"""Shared by the resume tests: track part of a sequence into a fresh store, then let the actor resume."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gtr.tracking.tracker import OnlineTracker, TrackerConfig
from storage.store import RunStore
from workflows.ingest import ingest_sequence
from workflows.track import TrackingActor


def track_then_resume(seq_dir: Path, config: dict, stop: int, store_path: Path) -> tuple[dict, np.ndarray]:
    """Ingest ``seq_dir`` into ``store_path``, track frames 0..stop-1 with a tracker of ``config`` as a
    run stopped there would have, then run the ``TrackingActor`` on the store; returns (its summary, the
    final poses [N, 4, 4])."""
    ingest_sequence(str(seq_dir), str(store_path), progress=False)
    store = RunStore.open(store_path)
    tracker = OnlineTracker(store.K, TrackerConfig(**config))
    for index in range(stop):
        store.write_result(index, tracker.step(store.rgb(index), store.depth_m(index), store.mask(index), index=index))
    summary = TrackingActor(str(store_path), config).run(progress=False)
    return summary, RunStore.open(store_path).poses()
