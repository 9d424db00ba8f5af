"""Features: appearance complexity ordering, informativeness filters, 2D matching accuracy."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from gtr.io.sequence import open_sequence
from gtr.synth.generate import SynthSpec, generate_sequence
from gtr.tracking.features import (SiftDetector, appearance_complexity, informative_points, mask_bbox,
                                   motion_information, structure_tensors, to_gray)
from gtr.tracking.matching import DenseMatcher, match_descriptors, track_points


@pytest.fixture(scope="module")
def first_frames(tmp_path_factory):
    out = {}
    for name in ("box", "dino"):
        seq = open_sequence(generate_sequence(SynthSpec(object=name, frames=2), tmp_path_factory.mktemp(name),
                                              progress=False))
        out[name] = seq
    return out


def test_appearance_complexity_separates_rich_from_low_texture(first_frames):
    sift = SiftDetector()
    scores = {}
    for name, seq in first_frames.items():
        mask = seq.mask(0)
        scores[name] = appearance_complexity(sift.detect(to_gray(seq.rgb(0)), mask).points, mask)
    assert scores["box"] > 8.0 and scores["dino"] < 3.5, scores


def texture(seed=0, size=200):
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur((rng.random((size, size)) * 255).astype(np.uint8), (0, 0), 1.5)


def test_stripes_and_silhouette_points_are_not_informative():
    image = np.zeros((100, 100), np.uint8)
    image[::8] = 255
    image = cv2.GaussianBlur(image, (0, 0), 1.0)
    mask = np.zeros((100, 100), bool)
    mask[10:90, 10:90] = True
    corner_image = texture(size=100)
    points = np.array([[50.0, 50.0], [12.0, 50.0]], np.float32)  # inside, near the silhouette
    assert informative_points(points, corner_image, mask).tolist() == [True, False]
    assert informative_points(points[:1], image, mask).tolist() == [False]  # a stripe: edge-like


def test_motion_information_is_zero_along_a_stripe():
    image = np.zeros((60, 60), np.uint8)
    image[:, :] = (np.arange(60)[:, None] // 4 % 2) * 255  # horizontal bands: gradient is vertical
    tensors = structure_tensors(image, np.array([[30.0, 30.0]], np.float32))
    along = motion_information(tensors, np.array([[3.0, 0.0]]))
    across = motion_information(tensors, np.array([[0.0, 3.0]]))
    assert along[0] < 0.05 and across[0] > 0.95
    assert motion_information(tensors, np.array([[0.1, 0.0]]))[0] == 1.0  # no motion to test


def test_lk_recovers_a_known_shift():
    image = texture()
    shifted = np.roll(image, (3, 5), axis=(0, 1))
    points = np.array([[x, y] for x in range(40, 160, 20) for y in range(40, 160, 20)], np.float32)
    moved, ok = track_points(image, shifted, points, points + [4.0, 2.0], window=11)
    assert ok.mean() > 0.9
    np.testing.assert_allclose(moved[ok] - points[ok], np.tile([5.0, 3.0], (ok.sum(), 1)), atol=0.1)


def test_dense_matcher_recovers_a_known_shift():
    image = texture()
    shifted = np.roll(image, (2, 4), axis=(0, 1))
    mask = np.zeros(image.shape, bool)
    mask[50:150, 50:150] = True
    ref, cur = DenseMatcher(step_px=8).match(image, shifted, mask)
    assert len(ref) > 100
    np.testing.assert_allclose(np.median(cur - ref, axis=0), [4.0, 2.0], atol=0.1)


def test_descriptor_matching_finds_the_same_keypoints(first_frames):
    seq = first_frames["box"]
    sift = SiftDetector()
    a = sift.detect(to_gray(seq.rgb(0)), seq.mask(0))
    pairs = match_descriptors(a.descriptors, a.descriptors)
    assert len(pairs) > 0.5 * len(a) and (pairs[:, 0] == pairs[:, 1]).mean() > 0.9


def test_lazy_descriptors_equal_the_joint_detect_and_compute(first_frames):
    """Descriptors are computed only when read (keyframes, re-localisation); they must be OpenCV's joint
    detectAndCompute result bit for bit, or the re-localisation's matches would change."""
    sift = SiftDetector()
    for seq in first_frames.values():
        gray, mask = to_gray(seq.rgb(1)), seq.mask(1)
        lazy = sift.detect(gray, mask)
        x0, y0, x1, y1 = mask_bbox(mask, margin=8)   # the crop the detector works on
        joint, descriptors = sift.sift.detectAndCompute(gray[y0:y1, x0:x1],
                                                        mask[y0:y1, x0:x1].astype(np.uint8) * 255)
        assert len(lazy) == len(joint) > 0
        np.testing.assert_array_equal(lazy.points, np.array([k.pt for k in joint], np.float32)
                                      + np.array([x0, y0], np.float32))
        np.testing.assert_array_equal(lazy.descriptors, descriptors)
        np.testing.assert_array_equal(lazy.subset(np.arange(len(lazy)) % 2 == 0).descriptors, descriptors[::2])
