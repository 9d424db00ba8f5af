"""Ingestion: copy a validated sequence's frames into the run store, resuming where a run stopped."""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from gtr.errors import GtrError, Problem
from gtr.io.sequence import DEPTH_UNIT_M, Sequence, open_sequence
from gtr.prompt_mask import PromptError, mask_from_prompt, overlay, parse_prompt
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


def first_mask_from_prompt(seq: Sequence, text, out_dir: Path) -> Path:
    """Frame 0's object mask from a ``first_mask`` prompt (``box:x0,y0,x1,y1``, ``point:u,v`` or a list of 4 or
    2 pixel coordinates: ``gtr.prompt_mask.parse_prompt``), written to
    ``out_dir/first_mask.png`` (uint8, 255 = object) with ``first_mask_overlay.png`` (the mask and the
    prompt over the frame) for the user to check; returns the mask's path. A prompt that cannot be
    parsed or finds nothing object-like is a ``GtrError`` naming frame 0's image."""
    try:
        prompt = parse_prompt(text, seq.width, seq.height)
        rgb = seq.rgb(0)
        mask = mask_from_prompt(rgb, seq.depth_m(0), seq.K, prompt)
    except PromptError as exc:
        raise GtrError([Problem(seq.rgb_paths[0], str(exc))]) from None
    path = out_dir / "first_mask.png"
    cv2.imwrite(str(path), mask.astype(np.uint8) * 255)
    cv2.imwrite(str(out_dir / "first_mask_overlay.png"), overlay(rgb, mask, prompt)[..., ::-1])
    log.info("first mask from %s: %d pixels -> %s (check %s)", prompt, int(mask.sum()), path,
             out_dir / "first_mask_overlay.png")
    return path


def ingest_sequence(sequence: str, store_path: str, progress: bool = True, depth_scale_m: float = DEPTH_UNIT_M,
                    first_mask: str | None = None) -> dict:
    """Write every frame not yet in the store; returns ``{"written": n, "status": ...}``.

    Runs as a Ray task (``ray.remote(**cfg.ray.remote)(ingest_sequence)``) or as a plain function.
    The sequence has been validated by the driver; here it is only re-opened. Depth is stored in mm
    (``depth_scale_m``: metres per unit of the input's depth PNGs). ``first_mask``: a mask PNG that
    replaces frame 0's (:func:`first_mask_from_prompt`).
    """
    seq = open_sequence(sequence, check_images=False, depth_scale_m=depth_scale_m,
                        first_mask_required=first_mask is None)
    store = RunStore.open_or_create(Path(store_path), seq.frame_ids, seq.height, seq.width, seq.K,
                                    gt_ob_in_cam=seq.gt_poses(), source=str(Path(sequence).resolve()))
    files = input_fingerprint(seq)
    if first_mask is not None:  # its content, not its date: the same prompt rewrites the same mask
        files["first_mask"] = [hashlib.sha1(Path(first_mask).read_bytes()).hexdigest()]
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
        mask = cv2.imread(first_mask, cv2.IMREAD_GRAYSCALE) > 0 if index == 0 and first_mask else seq.mask(index)
        store.write_frame(index, seq.rgb(index), seq.depth_mm(index), mask, seq.occluder(index))
    return {"written": len(todo), "status": store.status().summary()}
