"""Print images: static shading removed by the median over a spinning object's keyframes."""

from __future__ import annotations

import numpy as np

from gtr.tracking.direct import photometric_image
from gtr.tracking.print_image import mask_box, print_image, static_background

H, W = 60, 80


def _spinning_images(count: int, step_px: int, drift_px: tuple[int, int] = (0, 0)):
    """A shaded band fixed to the camera (a can's terminator and highlight), sparse dark print marks moving
    ``step_px`` per image across it, the whole drifting by ``drift_px`` per image; uint8 images."""
    x = np.arange(W, dtype=np.float64)
    shading = 60.0 + 150.0 * np.exp(-((x - 30.0) / 12.0) ** 2)  # a highlight at x = 30
    shading[50:] *= 0.5                                          # and a shadow edge at x = 50
    images, prints = [], []
    for i in range(count):
        paper = np.ones((H, W))
        for mark in (5, 37, 61):                                 # three thin marks, moving right
            column = (mark + i * step_px) % W
            paper[20:40, column:column + 2] = 0.25
        image = np.clip(paper * shading[None, :], 0, 255)
        shift = np.float32([[1, 0, i * drift_px[0]], [0, 1, i * drift_px[1]]])
        import cv2

        images.append(cv2.warpAffine(image.astype(np.float32), shift, (W, H), borderMode=cv2.BORDER_REPLICATE))
        prints.append(cv2.warpAffine(paper.astype(np.float32), shift, (W, H), borderMode=cv2.BORDER_REPLICATE))
    return images, prints


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a[15:45, 5:75].ravel(), b[15:45, 5:75].ravel())[0, 1])


def test_the_median_over_a_spin_keeps_the_shading_and_the_print_image_keeps_the_marks():
    images, prints = _spinning_images(9, step_px=4)
    box = (0, 0, W, H)
    background = static_background(images, [np.zeros(2)] * len(images), box)
    shading_row = images[0][10]                                   # a row without marks: the shading alone
    assert np.abs(background[30] - shading_row).max() < 1.0       # the marks are gone from the median
    last = images[-1]
    printed = print_image(last, background, box)
    truth = photometric_image(prints[-1] * 128.0)
    assert _correlation(printed, truth) > 0.9
    # The shadow edge fixed to the camera (a row without marks) is strong in the plain normalised image and
    # gone from the print image: it would vote for "no spin".
    edge = slice(44, 56)
    assert np.abs(photometric_image(last)[10, edge]).max() > 1.0
    assert np.abs(printed[10, edge]).max() < 0.1


def test_shifts_follow_the_object_when_it_drifts():
    images, prints = _spinning_images(9, step_px=4, drift_px=(1, 0))
    box = (0, 0, W, H)
    count = len(images)
    shifts = [np.array([(count - 1 - i) * 1.0, 0.0]) for i in range(count)]  # each onto the last image
    aligned = print_image(images[-1], static_background(images, shifts, box), box)
    unaligned = print_image(images[-1], static_background(images, [np.zeros(2)] * count, box), box)
    truth = photometric_image(prints[-1] * 128.0)
    assert _correlation(aligned, truth) > 0.9 > _correlation(unaligned, truth) + 0.1


def test_mask_box_grows_and_clips():
    mask = np.zeros((H, W), bool)
    mask[2:10, 70:78] = True
    assert mask_box(mask, margin_px=4) == (66, 0, 80, 14)
    assert mask_box(np.zeros((H, W), bool)) is None
