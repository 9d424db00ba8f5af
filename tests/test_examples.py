"""The live-tracking example: a folder read as a camera gives the poses the tracker gives on it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from gtr.io.sequence import open_sequence
from gtr.prompt_mask import MaskPrompt, mask_from_prompt

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "live_tracking.py"


def test_the_live_example_tracks_a_folder_from_a_box_prompt_like_the_tracker(small_sequence, tmp_path):
    from workflows.heldout import composed_config, track_sequence

    seq = open_sequence(small_sequence)
    ys, xs = np.nonzero(seq.mask(0))
    box = (int(xs.min()) - 10, int(ys.min()) - 10, int(xs.max()) + 11, int(ys.max()) + 11)
    out = tmp_path / "poses.txt"
    done = subprocess.run([sys.executable, str(EXAMPLE), "--folder", str(small_sequence), "--first-mask",
                           ",".join(map(str, box)), "--poses-out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.strip().splitlines()
    assert len(lines) == len(seq) + 1 and "frames/s" in lines[-1] and "confidence 1.00" in lines[0], lines
    mask = mask_from_prompt(seq.rgb(0), seq.depth_m(0), seq.K, MaskPrompt("box", box))
    expected = track_sequence(seq, composed_config([]), first_mask_only=True, first_mask=mask)["poses"]
    np.testing.assert_allclose(np.loadtxt(out).reshape(-1, 4, 4), expected, atol=1e-9)
