"""A first mask from a box or a point prompt, checked against the generator's first mask."""

from __future__ import annotations

import numpy as np
import pytest

from gtr.io.sequence import open_sequence
from gtr.prompt_mask import MaskPrompt, PromptError, mask_from_prompt, overlay, parse_prompt
from gtr.synth.generate import SynthSpec, generate_sequence

CLASSES = ("box", "can", "bottle", "spray", "drill", "dino")


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def _box_around(mask: np.ndarray, margin: int) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    height, width = mask.shape
    return (max(int(xs.min()) - margin, 0), max(int(ys.min()) - margin, 0),
            min(int(xs.max()) + 1 + margin, width), min(int(ys.max()) + 1 + margin, height))


@pytest.mark.parametrize("noise,variety", [("none", "classic"), ("real", "random")])
def test_a_box_or_a_point_prompt_gives_the_first_mask_of_every_class(tmp_path, noise, variety):
    """Every class, the default generator noise-free and randomised prints with sensor noise (a table,
    cast shadows): a loose box (12 px margin) and a point at the mask's median both give IoU >= 0.9."""
    for index, name in enumerate(CLASSES):
        spec = SynthSpec(object=name, frames=2, width=320, height=240, noise=noise, variety=variety,
                         seed=3000 + index)
        seq = open_sequence(generate_sequence(spec, tmp_path / f"{name}_{noise}", progress=False))
        truth = seq.mask(0)
        ys, xs = np.nonzero(truth)
        for prompt in (MaskPrompt("box", _box_around(truth, 12)),
                       MaskPrompt("point", (int(np.median(xs)), int(np.median(ys))))):
            found = mask_from_prompt(seq.rgb(0), seq.depth_m(0), seq.K, prompt)
            assert _iou(found, truth) >= 0.9, (name, noise, str(prompt), _iou(found, truth))
        if name == "box":  # the overlay shows the mask and the prompt over the frame
            picture = overlay(seq.rgb(0), found, prompt)
            assert picture.shape == seq.rgb(0).shape and picture.dtype == np.uint8
            assert not np.array_equal(picture[truth], seq.rgb(0)[truth])


def test_prompts_are_parsed_and_bad_ones_say_why():
    assert parse_prompt("box:10,20,110,220", 640, 480) == MaskPrompt("box", (10, 20, 110, 220))
    assert parse_prompt(" point : 320, 240 ", 640, 480) == MaskPrompt("point", (320, 240))
    assert str(parse_prompt("box:1,2,30,40")) == "box:1,2,30,40"
    assert parse_prompt([1, 2, 30, 40]) == MaskPrompt("box", (1, 2, 30, 40))
    assert parse_prompt((5, 6)) == MaskPrompt("point", (5, 6))
    with pytest.raises(PromptError, match="4 numbers"):
        parse_prompt([1, 2, 3])
    for text, words in (("circle:1,2,3", "expected box"), ("box:1,2,3", "takes 4 numbers"),
                        ("box:50,50,20,80", "x1 > x0"), ("box:0,0,700,100", "outside the 640x480"),
                        ("point:1.5,2", "expected box"), ("point:640,10", "outside")):
        with pytest.raises(PromptError, match=words):
            parse_prompt(text, 640, 480)


def test_a_box_on_the_empty_table_finds_no_object(small_sequence):
    """A box drawn where only the table and the wall are: a clear error, not a mask of the table."""
    seq = open_sequence(small_sequence)
    truth = seq.mask(0)
    ys, xs = np.nonzero(truth)
    x0 = 2 if xs.min() > 80 else int(xs.max()) + 10  # beside the object
    box = MaskPrompt("box", (x0, int(ys.max()) + 4, x0 + 60, min(int(ys.max()) + 60, seq.height)))
    with pytest.raises(PromptError, match="no object-like region|pixels with depth"):
        mask_from_prompt(seq.rgb(0), seq.depth_m(0), seq.K, box)
