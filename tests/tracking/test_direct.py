"""Joint photometric + geometric refinement: Jacobians (float64 finite differences) and accuracy."""

from __future__ import annotations

import numpy as np

from gtr.geometry import geodesic_deg, make_pose, rotation_about, transform_points, invert_pose
from gtr.lie import se3_exp as _exp
from gtr.tracking.direct import (GeometricTarget, align, anchor_terms, geometric_terms, photometric_image,
                                 sample_target, unobservable_anchor)
from gtr.tracking.features import to_gray
from gtr.tracking.object_model import frame_cloud

POSE = make_pose(rotation_about([1, 2, 3], 0.5), np.array([0.1, 0.0, 0.5]))


def numeric_jacobian(f, pose, *args):
    return np.stack([(f(_exp(e) @ pose, *args)[0] - f(_exp(-e) @ pose, *args)[0]) / 2e-6
                     for e in np.eye(6) * 1e-6], axis=1)


def test_geometric_and_anchor_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(30, 3))
    target = GeometricTarget(rng.normal(size=(30, 3)) * 0.05 + [0, 0, 0.5], rng.normal(size=(30, 3)) * 0.05,
                             normals / np.linalg.norm(normals, axis=1, keepdims=True))
    np.testing.assert_allclose(geometric_terms(POSE, target)[1], numeric_jacobian(geometric_terms, POSE, target),
                               atol=1e-7)
    start = POSE @ _exp(np.array([0.01, 0, 0, 0, 0.01, 0]))
    anchors = rng.normal(size=(8, 3)) * 0.05
    np.testing.assert_allclose(anchor_terms(POSE, start, anchors)[1],
                               numeric_jacobian(anchor_terms, POSE, start, anchors), atol=1e-7)


def test_refinement_recovers_a_perturbation_on_a_bottle(bottle_sequence):
    """The texture fixes the spin that the bottle's shape cannot see; the shape fixes the rest."""
    seq = bottle_sequence
    kf, cur = 2, 5
    target = sample_target(photometric_image(to_gray(seq.rgb(kf))), seq.depth_m(kf), seq.mask(kf), seq.K,
                           seq.gt_pose(kf))
    cloud = frame_cloud(seq.depth_m(cur), seq.K, seq.mask(cur), 0.003)
    points = np.asarray(cloud.points)
    geometric = GeometricTarget(points, transform_points(invert_pose(seq.gt_pose(cur)), points),
                                np.asarray(cloud.normals) @ seq.gt_pose(cur)[:3, :3])
    truth = seq.gt_pose(cur)
    start = make_pose(rotation_about([0.2, 0.3, 1.0], np.radians(2.0)), np.array([0.002, -0.001, 0.0])) @ truth
    result = align(start, seq.K, target, photometric_image(to_gray(seq.rgb(cur))), geometric, 0.001)
    assert geodesic_deg(result.ob_in_cam[:3, :3], truth[:3, :3]) < 0.3
    assert np.linalg.norm(result.ob_in_cam[:3, 3] - truth[:3, 3]) < 0.001
    # Without the image term nothing moves the spin back (only the anchor-free geometry).
    alone = align(start, seq.K, None, None, geometric, 0.001)
    assert np.linalg.norm(alone.ob_in_cam[:3, 3] - truth[:3, 3]) < 0.001


def _bottle_geometry(seq, index):
    cloud = frame_cloud(seq.depth_m(index), seq.K, seq.mask(index), 0.003)
    points = np.asarray(cloud.points)
    return GeometricTarget(points, transform_points(invert_pose(seq.gt_pose(index)), points),
                           np.asarray(cloud.normals) @ seq.gt_pose(index)[:3, :3])


def test_unobservable_anchor_ties_the_spin_of_a_bottle(bottle_sequence):
    """Geometry alone does not see a bottle's spin: the anchor ties that direction in full, and at most
    one more (the bottle's shoulders see its axial shift only weakly)."""
    seq, cur = bottle_sequence, 5
    truth = seq.gt_pose(cur)
    weight = 1000.0 / 0.001 ** 2
    anchor = unobservable_anchor(truth, _bottle_geometry(seq, cur), 1000.0, 0.001)
    axis, centre = truth[:3, :3] @ [0.0, 0.0, 1.0], truth[:3, 3]   # the symmetry axis (object z), camera frame
    points = _bottle_geometry(seq, cur).points_cam
    radius = np.sqrt(((points - points.mean(0)) ** 2).sum(1).mean())
    spin = np.concatenate([axis, np.cross(centre, axis)])          # left tangent [ω, v]: rotation about the axis
    assert spin @ anchor @ spin > 0.9 * weight * radius ** 2
    assert np.linalg.matrix_rank(anchor, tol=1e-6 * np.abs(anchor).max()) <= 2


def test_lost_frame_refinement_fixes_the_tilt_and_keeps_the_predicted_spin(bottle_sequence):
    seq, cur = bottle_sequence, 5
    truth = seq.gt_pose(cur)
    geometric = _bottle_geometry(seq, cur)
    spun = truth @ make_pose(rotation_about([0, 0, 1], np.radians(2.0)), np.zeros(3))
    start = spun @ make_pose(rotation_about([1, 0, 0], np.radians(2.0)), np.array([0.002, 0.0, 0.0]))
    anchor = unobservable_anchor(start, geometric, 1000.0, 0.001)
    result = align(start, seq.K, None, None, geometric, 0.001, blind_anchor=anchor).ob_in_cam
    assert geodesic_deg(result[:3, :3], spun[:3, :3]) < 0.2       # tilt removed, spin kept
    assert np.linalg.norm(result[:3, 3] - spun[:3, 3]) < 0.0005
    # The firm all-direction anchor (lost_anchor = all) keeps the tilt error too.
    corners = geometric.model_points[:8]
    firm = align(start, seq.K, None, None, geometric, 0.001, anchors_obj=corners, anchor_points=1000.0).ob_in_cam
    assert geodesic_deg(firm[:3, :3], spun[:3, :3]) > 1.0


def test_static_appearance_samples_are_dropped():
    """Samples on appearance that stays put in the image (a highlight, a shadow edge) are dropped; samples
    where the print moved are kept."""
    from gtr.tracking.direct import PhotometricTarget, drop_static_samples

    rng = np.random.default_rng(0)
    keyframe = 3.0 * rng.normal(size=(60, 80)).astype(np.float32)  # normalised units: a strong print
    current = keyframe.copy()
    current[:, 40:] = np.roll(keyframe, 3, axis=1)[:, 40:]  # the right half moved by 3 px
    pixels = np.stack(np.meshgrid(np.arange(5, 75, 5), np.arange(5, 55, 5)), -1).reshape(-1, 2)
    target = PhotometricTarget(pixels, np.ones((len(pixels), 3)), keyframe, np.eye(4))
    kept = drop_static_samples(target, current, tolerance=0.3, blur_px=0.5)
    assert np.all(kept.pixels[:, 0] >= 38) and len(kept) > 0.8 * np.sum(pixels[:, 0] >= 40)


def test_spin_scan_finds_the_spin_from_the_print_and_says_when_it_cannot(bottle_sequence):
    """The 1-D scan about the bottle's axis recovers a 3° spin error from the print; on an image without a
    print (the keyframe's own flat mean) the curve is flat and the scan gives no answer (None)."""
    from gtr.tracking.direct import blind_rotation_axis, spin_scan

    seq = bottle_sequence
    kf, cur = 2, 5
    image = photometric_image(to_gray(seq.rgb(cur)))
    target = sample_target(photometric_image(to_gray(seq.rgb(kf))), seq.depth_m(kf), seq.mask(kf), seq.K,
                           seq.gt_pose(kf))
    truth = seq.gt_pose(cur)
    axis = blind_rotation_axis(truth, _bottle_geometry(seq, cur))
    assert axis is not None
    direction, point = axis
    spin = rotation_about(direction, np.radians(3.0))
    start = make_pose(spin, point - spin @ point) @ truth
    found, angle = spin_scan(start, seq.K, target, image, axis, 8.0, 0.5, min_gain=0.0, min_distinct=0.15)
    assert angle is not None and abs(angle + 3.0) < 0.75
    assert geodesic_deg(found[:3, :3], truth[:3, :3]) < 0.75
    flat = np.zeros_like(image)
    kept, none = spin_scan(start, seq.K, target, flat, axis, 8.0, 0.5, min_gain=0.0, min_distinct=0.15)
    assert none is None and np.array_equal(kept, start)
    # the angles about where static appearance lines up are never the answer; elsewhere the scan is unchanged
    _, same = spin_scan(start, seq.K, target, image, axis, 8.0, 0.5, min_gain=0.0, min_distinct=0.15,
                        static_deg=5.0, exclusion_deg=1.5)
    assert same == angle
    _, other = spin_scan(start, seq.K, target, image, axis, 8.0, 0.5, min_gain=0.0, min_distinct=0.15,
                         static_deg=-3.0, exclusion_deg=1.5)
    assert other is None or abs(other + 3.0) > 1.5



def test_a_lost_frame_slides_back_along_the_axis_its_rim_sees_and_keeps_the_spin(bottle_sequence):
    """A bottle's axial slide is seen by its shoulders and rim, weakly but truly (eigenvalue share ~0.03
    of the strongest direction), its spin not at all (~0.001). With one bar for both (0.05) a lost frame
    held the slide of its prediction too, and a coasted prediction that slid (dev spray s1002: 42 mm along
    its axis) never came back; the translation bar (0.01) frees it."""
    seq, cur = bottle_sequence, 5
    truth = seq.gt_pose(cur)
    geometric = _bottle_geometry(seq, cur)
    axis = truth[:3, :3] @ [0.0, 0.0, 1.0]
    spun = truth @ make_pose(rotation_about([0, 0, 1], np.radians(2.0)), np.zeros(3))
    start = make_pose(np.eye(3), 0.003 * axis) @ spun           # 3 mm along the axis, 2° of spin
    results = {}
    for bar in (None, 0.01):
        anchor = unobservable_anchor(start, geometric, 1000.0, 0.001, 0.05, bar)
        results[bar] = align(start, seq.K, None, None, geometric, 0.001, blind_anchor=anchor).ob_in_cam
    slide = {bar: abs(float((pose[:3, 3] - spun[:3, 3]) @ axis)) for bar, pose in results.items()}
    assert slide[None] > 0.002 and slide[0.01] < 0.0005, slide
    assert geodesic_deg(results[0.01][:3, :3], spun[:3, :3]) < 0.2  # the spin is still the prediction's
