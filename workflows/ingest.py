"""Ingestion: copy a validated sequence's frames into the run store, resuming where a run stopped."""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from gtr.io.sequence import open_sequence
from storage.store import RunStore


def ingest_sequence(sequence: str, store_path: str, progress: bool = True) -> dict:
    """Write every frame not yet in the store; returns ``{"written": n, "status": ...}``.

    Runs as a Ray task (``ray.remote(**cfg.ray.remote)(ingest_sequence)``) or as a plain function.
    The sequence has been validated by the driver; here it is only re-opened.
    """
    seq = open_sequence(sequence, check_images=False)
    store = RunStore.open_or_create(Path(store_path), seq.frame_ids, seq.height, seq.width, seq.K,
                                    gt_ob_in_cam=seq.gt_poses(), source=str(Path(sequence).resolve()))
    store.verify_frames()
    done = store.frames_done("ingest")
    todo = [i for i in range(len(seq)) if not done[i]]
    for index in tqdm(todo, desc="ingest", disable=not progress, leave=False):
        store.write_frame(index, seq.rgb(index), seq.depth_mm(index), seq.mask(index))
    return {"written": len(todo), "status": store.status().summary()}
