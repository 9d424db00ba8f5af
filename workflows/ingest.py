"""Ingestion: copy a validated sequence's frames into the run store, resuming where a run stopped."""

from __future__ import annotations

import logging
from pathlib import Path

from tqdm import tqdm

from gtr.io.sequence import DEPTH_UNIT_M, Sequence, open_sequence
from storage.store import RunStore, changed_keys

log = logging.getLogger("gtr")


def input_fingerprint(seq: Sequence) -> dict:
    """{file path relative to the sequence: [size bytes, mtime ns]} of every input file ingest reads, and
    the depth scale when it is not millimetres."""
    paths = [seq.root / "cam_K.txt", *seq.rgb_paths, *seq.depth_paths, *(p for p in seq.mask_paths if p),
             *(p for p in seq.occluder_paths if p)]
    files = {str(p.relative_to(seq.root)): [p.stat().st_size, p.stat().st_mtime_ns] for p in paths}
    if seq.depth_scale_m != DEPTH_UNIT_M:
        files["depth_scale"] = [seq.depth_scale_m]
    return files


def ingest_sequence(sequence: str, store_path: str, progress: bool = True, depth_scale_m: float = DEPTH_UNIT_M
                    ) -> dict:
    """Write every frame not yet in the store; returns ``{"written": n, "status": ...}``.

    Runs as a Ray task (``ray.remote(**cfg.ray.remote)(ingest_sequence)``) or as a plain function.
    The sequence has been validated by the driver; here it is only re-opened. Depth is stored in mm
    (``depth_scale_m``: metres per unit of the input's depth PNGs).
    """
    seq = open_sequence(sequence, check_images=False, depth_scale_m=depth_scale_m)
    store = RunStore.open_or_create(Path(store_path), seq.frame_ids, seq.height, seq.width, seq.K,
                                    gt_ob_in_cam=seq.gt_poses(), source=str(Path(sequence).resolve()))
    files = input_fingerprint(seq)
    before = store.fingerprint("ingest")
    if before is not None and before != files:
        changed = changed_keys(before, files)
        log.warning("%s: %d input file(s) changed since the last run (first: %s): ingesting and tracking again",
                    seq.root, len(changed), changed[0])
        store.invalidate("ingest")
    store.set_fingerprint("ingest", files)
    store.verify_frames()
    done = store.frames_done("ingest")
    todo = [i for i in range(len(seq)) if not done[i]]
    for index in tqdm(todo, desc="ingest", disable=not progress, leave=False):
        store.write_frame(index, seq.rgb(index), seq.depth_mm(index), seq.mask(index), seq.occluder(index))
    return {"written": len(todo), "status": store.status().summary()}
