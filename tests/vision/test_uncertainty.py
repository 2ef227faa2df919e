"""The reported uncertainty covers the real error (vision/uncertainty.py, issue 11): the lens-bow
correction, the covariance terms, and the figures on real photographs and renders.

"Confidently wrong" (an accepted yaw off by > 2 deg that reports a std below 0.5 deg) is the
failure a filter cannot survive: it is checked on the York Urban photographs (skipped without
../shared) and on rendered lenses."""

import math

import numpy as np
import pytest

from robotd.drivers.sim.render import CorridorRenderer
from robotd.drivers.sim.world import CorridorWorld
from robotd.tools.eval.consistency import confidently_wrong, z_stats
from robotd.tools.eval.lens_models import camera as lens_camera
from robotd.tools.eval.lens_models import mean_nees, measure_lens
from robotd.tools.eval.vision_synthetic import run, summarise
from robotd.tools.eval.vp_real import evaluate, load_scenes, robotd_vp
from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, Corridor, yaw_pitch_from_vanishing_point
from robotd.vision.pipeline import VisionPipeline
from robotd.vision.uncertainty import (
    EXACT_CALIBRATION,
    UncertaintyParams,
    bow_residual_px,
    stripe_pairs,
    through_lines,
    vp_cov_terms,
    vp_lines_terms,
    yaw_var_from_vp,
)


def _fitted_segment(camera: CameraModel, start_px, end_px) -> tuple[np.ndarray, np.ndarray]:
    """A straight ideal line imaged through the lens, fitted as a straight segment in the distorted
    image as the Hough stage does (TLS over dense points, ends projected onto the fit); and the
    ideal line's unit normal and a point on it."""
    t = np.linspace(0.0, 1.0, 400)[:, None]
    ideal = np.asarray(start_px, float) + t * (np.asarray(end_px, float) - np.asarray(start_px, float))
    rays = np.column_stack([ideal, np.ones(len(ideal))]) @ np.linalg.inv(camera.K).T
    distorted = camera.project(rays)
    mean = distorted.mean(axis=0)
    direction = np.linalg.svd(distorted - mean)[2][0]
    along = (distorted - mean) @ direction
    segment = np.concatenate([mean + along.min() * direction, mean + along.max() * direction])
    line = np.asarray(end_px, float) - np.asarray(start_px, float)
    normal = np.array([-line[1], line[0]]) / np.linalg.norm(line)
    return segment, np.concatenate([normal, np.asarray(start_px, float)])


@pytest.mark.parametrize("lens", ["plumb_bob", "equidistant"])
def test_bow_correction_puts_the_ends_of_a_curved_edge_on_the_ideal_line(lens):
    camera = lens_camera(lens)
    segment, (nx, ny, px, py) = _fitted_segment(camera, (60.0, 400.0), (260.0, 440.0))   # near a corner
    plain = camera.undistort_points(segment.reshape(2, 2))
    corrected, bow = camera.undistort_segments(segment[None, :])

    def offsets(points):
        return np.abs((points - (px, py)) @ (nx, ny))
    assert offsets(plain).max() > 0.5                       # the straight fit's ends are off the line...
    assert offsets(corrected.reshape(2, 2)).max() < 0.15    # ...the bow correction puts them back
    assert abs(bow[0]) > 0.5


def test_without_distortion_segments_are_unchanged_and_have_no_bow():
    camera = CameraModel(640, 480, np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), np.zeros(5))
    ends = np.array([[10.0, 20.0, 300.0, 200.0], [400.0, 100.0, 600.0, 110.0]])
    corrected, bow = camera.undistort_segments(ends)
    np.testing.assert_array_equal(corrected, ends)
    np.testing.assert_array_equal(bow, 0.0)


def test_focal_length_term_is_e_sin_cos_of_the_yaw():
    camera = CameraModel(640, 480, np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), np.zeros(5))
    params = UncertaintyParams(calibration_std_px=0.0, focal_length_rel_std=0.02)
    for yaw_deg in (0.0, 20.0, 45.0):
        vp = np.array([320.0 + 500.0 * math.tan(math.radians(yaw_deg)), 240.0])
        terms = vp_cov_terms(camera, vp, np.zeros((2, 2)), np.zeros(2), params)
        std = math.sqrt(yaw_var_from_vp(camera, vp, terms["focal length"]))
        expected = 0.02 * math.sin(math.radians(yaw_deg)) * math.cos(math.radians(yaw_deg))
        assert std == pytest.approx(expected, rel=1e-3, abs=1e-12)


def test_yaw_variance_gradient_is_the_derivative_of_the_yaw_of_the_vp():
    camera = CameraModel(640, 480, np.array([[500.0, 0, 322], [0, 510.0, 236], [0, 0, 1]]), np.zeros(5))
    covs = np.array([[[4.0, 1.0], [1.0, 9.0]], [[0.25, -0.1], [-0.1, 1.0]]])
    for vp in (np.array([700.0, 150.0]), np.array([100.0, 300.0]), np.array([322.0, 236.0])):
        step = 1e-4
        gradient = [(yaw_pitch_from_vanishing_point(camera, *(vp + d))[0]
                     - yaw_pitch_from_vanishing_point(camera, *(vp - d))[0]) / (2 * step)
                    for d in (np.array([step, 0.0]), np.array([0.0, step]))]
        expected = [float(np.array(gradient) @ c @ np.array(gradient)) for c in covs]
        assert yaw_var_from_vp(camera, vp, covs[0]) == pytest.approx(expected[0], rel=1e-7)
        np.testing.assert_allclose(yaw_var_from_vp(camera, vp, covs), expected, rtol=1e-7)


@pytest.mark.parametrize("lens", ["plumb_bob", "rational_polynomial", "equidistant"])
def test_bow_residual_is_what_the_two_thirds_rule_leaves_of_a_densely_fitted_curve(lens):
    """bow_residual_px against the rule applied by brute force: 4000 points of a straight line's
    curve, resampled uniformly along it in the distorted image (edge pixels), a total least squares
    fit, its ends corrected, and the corrected line's distance from the ideal one at the VP. Long
    lines near the image's edges keep tenths of a pixel; the lens without distortion none."""
    camera = lens_camera(lens)
    vp = np.array([camera.cx + 40.0, camera.cy - 10.0])
    ends = np.array([[20.0, 470.0], [620.0, 460.0], [30.0, 20.0], [600.0, 30.0], [330.0, 470.0]])
    lines = np.column_stack([ends, vp + 0.25 * (ends - vp)])
    expected = []
    for line in lines:
        ideal = line[:2] + np.linspace(0.0, 1.0, 4000)[:, None] * (line[2:] - line[:2])
        curve = camera.project(np.column_stack([ideal, np.ones(len(ideal))]) @ camera.K_inv.T)
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(curve, axis=0).T))])
        even = np.linspace(0.0, arc[-1], 4000)
        pixels = np.column_stack([np.interp(even, arc, curve[:, 0]), np.interp(even, arc, curve[:, 1])])
        centre = pixels.mean(axis=0)
        direction = np.linalg.svd(pixels - centre)[2][0]
        chord = np.concatenate([centre + (pixels[0] - centre) @ direction * direction,
                                centre + (pixels[-1] - centre) @ direction * direction])
        corrected = camera.undistort_segments(chord[None, :])[0][0]
        normal = np.array([-(line[3] - line[1]), line[2] - line[0]]) / np.hypot(line[2] - line[0], line[3] - line[1])
        along_corrected = corrected[2:] - corrected[:2]
        normal_corrected = np.array([-along_corrected[1], along_corrected[0]]) / np.linalg.norm(along_corrected)
        normal_corrected *= np.sign(normal @ normal_corrected)
        expected.append(normal @ (vp - line[:2]) - normal_corrected @ (vp - corrected[:2]))
    residual = bow_residual_px(camera, lines, vp)
    np.testing.assert_allclose(residual, expected, atol=0.01)
    assert np.abs(residual).max() > 0.03
    assert np.all(bow_residual_px(CameraModel(640, 480, camera.K, np.zeros(5)), lines, vp) == 0.0)


def test_lines_covariance_is_the_inverse_information_scaled_by_the_scatter():
    """Four lines through (400, 200), two of them a pixel off: the closed-form 2x2 inverse and
    condition test against numpy's, and the bow shift from the same fit."""
    vp = np.array([400.0, 200.0])
    ends = np.array([[0.0, 0.0], [0.0, 480.0], [100.0, 470.0], [640.0, 0.0]])
    lines = np.column_stack([ends, vp + (ends - vp) * 0.3])
    lines[1, 3] += 1.0
    lines[3, 2] += 1.0
    support, residual = np.array([100.0, 60.0, 80.0, 40.0]), np.array([0.3, 0.6, 0.5, 0.2])
    bow = np.array([0.5, -0.2, 0.0, 1.0])
    cov, shift = vp_lines_terms(lines, support, residual, vp, bow, 0.5, 4.0, clutter_share=0.0)
    direction = lines[:, 2:] - lines[:, :2]
    length = np.linalg.norm(direction, axis=1)
    normal = np.column_stack([-direction[:, 1], direction[:, 0]]) / length[:, None]
    mid = (lines[:, :2] + lines[:, 2:]) / 2
    variance = np.maximum(residual, 0.5) ** 2 / (support / 4.0) * (1 + 12 * np.sum((mid - vp) ** 2, axis=1) / length**2)
    information = (normal / variance[:, None]).T @ normal
    chi2 = np.sum(np.sum(normal * (vp - mid), axis=1) ** 2 / variance)
    assert chi2 / 2 > 1.0   # the two lines a pixel off make the scatter count
    np.testing.assert_allclose(cov, np.linalg.inv(information) * chi2 / 2, rtol=1e-12)
    np.testing.assert_allclose(shift, np.linalg.solve(information, normal.T @ (bow / variance)), rtol=1e-12)
    parallel = np.array([[0.0, 0.0, 100.0, 0.0], [0.0, 10.0, 100.0, 10.0], [0.0, 20.0, 100.0, 20.0]])
    assert np.all(np.isinf(vp_lines_terms(parallel, support[:3], residual[:3], vp, bow[:3], 0.5, 4.0)[0]))


def _edge(vp, along, across, near_px, far_px):
    """A segment from (300 px along, near_px across) to (60 px along, far_px across) of the VP."""
    return np.concatenate([vp + 300.0 * along + near_px * across, vp + 60.0 * along + far_px * across])


def test_a_stripes_two_edges_count_as_their_centre_line_in_the_scatter():
    """A seam 6 px wide near the camera: where it narrows toward the VP each edge is pushed out
    (2 px instead of 0.6 px off its centre at the far end), so each misses the VP by 1.75 px, the
    two opposite ways. For the scatter test the two are one line, their mean, which passes the VP:
    with three exact lines the covariance stays unscaled. The same misses 8.6 px apart are two
    lines and scale it up; two pieces of one broken line (one after the other) are not a stripe."""
    vp = np.array([320.0, 200.0])
    along = np.array([-0.6, 0.8])
    across = np.array([-along[1], along[0]])
    exact = [np.concatenate([vp + 250.0 * np.array(d), vp + 50.0 * np.array(d)])
             for d in ([0.6, 0.8], [0.8, 0.6], [1.0, 0.0])]
    seam = [_edge(vp, along, across, side * 3.0, side * 2.0) for side in (-1.0, 1.0)]
    lines = np.array(exact + seam)
    np.testing.assert_array_equal(stripe_pairs(lines, vp), [[3, 4]])
    support, residual, bow = np.full(5, 200.0), np.full(5, 0.3), np.zeros(5)
    normal, mid, variance = through_lines(lines, support, residual, vp, 0.5, 4.0)
    miss = np.sum(normal * (vp - mid), axis=1)
    np.testing.assert_allclose(np.abs(miss[3:]), 1.75, rtol=1e-4)   # (normal to the tilted edge)
    assert np.all(np.abs(miss[3:]) > 3 * np.sqrt(variance[3:]))       # each edge alone is far off
    information = (normal / variance[:, None]).T @ normal
    np.testing.assert_allclose(vp_lines_terms(lines, support, residual, vp, bow, 0.5, 4.0, clutter_share=0.0)[0],
                               np.linalg.inv(information), rtol=1e-12)
    apart = lines.copy()
    apart[3] = _edge(vp, along, across, -9.0, -3.2)   # misses the VP by -1.75 px, 8.6 px from the other
    assert len(stripe_pairs(apart, vp)) == 0
    normal, mid, variance = through_lines(apart, support, residual, vp, 0.5, 4.0)
    chi2 = np.sum(np.sum(normal * (vp - mid), axis=1) ** 2 / variance)
    np.testing.assert_allclose(vp_lines_terms(apart, support, residual, vp, bow, 0.5, 4.0, clutter_share=0.0)[0],
                               np.linalg.inv((normal / variance[:, None]).T @ normal) * chi2 / 3, rtol=1e-12)
    pieces = np.array([np.concatenate([vp + 300.0 * along, vp + 180.0 * along]),
                       np.concatenate([vp + 170.0 * along + across, vp + 60.0 * along + across])])
    assert len(stripe_pairs(pieces, vp)) == 0


def _clutter_reference(lines, support, residual, vp, share):
    """The clutter mixture of vp_lines_terms in numpy, for lines without stripe pairs: each line left
    out, the others' linearised VP shift s, the line's miss of their VP against its predicted
    variance (scaled by the others' scatter about their VP) and a random line's (D^2 / 2 more),
    and where the random line is likelier the sum of w s s^T."""
    normal, mid, variance = through_lines(lines, support, residual, vp, 0.5, 4.0)
    miss = np.sum(normal * (vp - mid), axis=1)
    weighted = normal / variance[:, None]
    information, moment = weighted.T @ normal, weighted.T @ miss
    total = np.zeros((2, 2))
    for k in range(len(lines)):
        others = np.linalg.inv(information - np.outer(weighted[k], normal[k]))
        shift = -others @ (moment - weighted[k] * miss[k])
        moved = miss + normal @ shift
        scale = max(1.0, (np.sum(moved**2 / variance) - moved[k] ** 2 / variance[k]) / (len(lines) - 3))
        predicted = scale * (variance[k] + normal[k] @ others @ normal[k])
        spread = np.sum((mid[k] - vp) ** 2) / 2
        corridor = np.exp(-0.5 * moved[k] ** 2 / predicted) / np.sqrt(predicted)
        random = np.exp(-0.5 * moved[k] ** 2 / (predicted + spread)) / np.sqrt(predicted + spread)
        if random > corridor:
            total += share * random / (share * random + (1 - share) * corridor) * np.outer(shift, shift)
    return total


def test_a_short_line_that_alone_fixes_the_vp_counts_as_possible_clutter():
    """Seed 16 result 678's geometry: five lines of one wall, 8 deg apart, meet at (320, 200); a
    29 px edge ending 15 px from there on their axis, across them, is the only line across their
    bundle and pins the VP along it. Passing 15 px beside their meeting point (clutter) it puts the
    least-squares VP 14.8 px off along the bundle, which the scatter cannot show (16 sigma); the
    mixture covers it (within 2 sigma). Passing through it, the term is a small part of the
    covariance. Both equal the numpy form of the mixture."""
    meet = np.array([320.0, 200.0])
    lines = [np.concatenate([meet + near * np.array([math.cos(a), math.sin(a)]),
                             meet + far * np.array([math.cos(a), math.sin(a)])])
             for a, near, far in ((math.radians(160.0), 60.0, 300.0), (math.radians(160.0), 320.0, 400.0),
                                  (math.radians(168.0), 50.0, 250.0), (math.radians(168.0), 270.0, 380.0),
                                  (math.radians(164.0), 330.0, 420.0))]
    along = np.array([math.cos(math.radians(164.0)), math.sin(math.radians(164.0))])
    across = np.array([-along[1], along[0]])
    support = np.array([60.0, 30.0, 85.0, 40.0, 50.0, 28.0])
    residual = np.array([0.3, 0.3, 0.3, 0.3, 0.3, 0.16])
    for offset_px, error_within in ((15.0, 2.0), (0.0, None)):
        centre = meet + offset_px * along     # the short edge's crossing of the bundle's axis
        edge = np.concatenate([centre + 29.0 * across, centre])    # ending on the bundle's axis
        all_lines = np.array(lines + [edge])
        assert len(stripe_pairs(all_lines, centre)) == 0
        vp, bow = meet.copy(), np.zeros(len(all_lines))
        for _ in range(3):    # the lines' least-squares VP, as the search's refit gives it
            normal, mid, variance = through_lines(all_lines, support, residual, vp, 0.5, 4.0)
            weighted = normal / variance[:, None]
            vp = np.linalg.solve(weighted.T @ normal, weighted.T @ np.sum(normal * mid, axis=1))
        cov, _ = vp_lines_terms(all_lines, support, residual, vp, bow, 0.5, 4.0)
        plain, _ = vp_lines_terms(all_lines, support, residual, vp, bow, 0.5, 4.0, clutter_share=0.0)
        np.testing.assert_allclose(cov - plain, _clutter_reference(all_lines, support, residual, vp, 0.02),
                                   rtol=1e-9, atol=1e-12)
        error_px = abs((vp - meet) @ along)
        if error_within is not None:
            assert error_px / math.sqrt(along @ plain @ along) > 10
            assert error_px / math.sqrt(along @ cov @ along) < error_within
        else:
            assert np.trace(cov - plain) < 0.1 * np.trace(plain)


def test_confidently_wrong_is_a_large_error_with_a_small_std():
    errors = np.radians([2.5, 2.5, 1.0, -3.0])
    stds = np.radians([0.3, 0.6, 0.1, 0.49])
    np.testing.assert_array_equal(confidently_wrong(errors, stds), [True, False, False, True])


def _half_stats(scores, parity):
    return z_stats([s.yaw_z for k, s in enumerate(scores) if k % 2 == parity and s.accepted])


def test_real_photographs_yaw_uncertainty_covers_the_error_on_both_halves(yud_dir):
    """Issue 11's targets on each half of the York Urban training images (the focal term's size
    came from these images: each half checks the other's slope)."""
    camera, scenes = load_scenes(yud_dir)
    scores = evaluate(camera, scenes, robotd_vp(camera, direct=False))
    for parity in (0, 1):
        stats = _half_stats(scores, parity)
        assert stats.count >= 20                               # most images still accepted
        assert 0.4 <= stats.median_abs <= 1.2, stats
        assert stats.beyond_3 <= 0.10, stats
        assert stats.max_abs <= 6.0, stats
    accepted = [s for s in scores if s.accepted]
    assert not confidently_wrong([s.yaw_error_rad for s in accepted], [s.yaw_std_rad for s in accepted]).any()
    # every accepted image's variance is the sum of its named terms
    for s in accepted:
        assert sum(s.yaw_var_terms.values()) == pytest.approx(s.yaw_std_rad**2, rel=1e-9)


@pytest.mark.parametrize("lens", ["plumb_bob", "rational_polynomial", "equidistant"])
def test_rendered_wide_lenses_have_an_honest_covariance(lens):
    """NEES within [0.5, 2] on lens_models' 40 poses of seed 1 (1.63 / 0.87 / 0.63). Without a
    lens-bow term plumb_bob and equidistant gave 2.5 and 4.4 (overconfident yaw); with 1/3 of the
    correction's whole shift as that term, rational_polynomial gave 0.17 (its real residual is far
    smaller: the term now is the computed residual of the correction, bow_residual_px)."""
    errors, covs = measure_lens(lens, poses=40, seed=1)
    assert len(errors) >= 36
    assert 0.5 <= mean_nees(errors, covs) <= 2.0
    assert not confidently_wrong(errors[:, 0], np.sqrt(covs[:, 0, 0])).any()


def test_rendered_corridors_are_never_confidently_wrong():
    """One pose per setting of eval.vision_synthetic (144 measurements: both lenses, both sizes,
    clean and degraded, three kinds of prior)."""
    results = run(poses_per_setting=1, seed=1, log=lambda *args, **kwargs: None)
    summary = summarise(results)
    assert summary.accepted >= 100
    assert summary.confidently_wrong == 0
    assert summary.gross_accepted == 0


def test_yaw_variance_is_the_sum_of_its_terms_and_the_calibration_adds_the_focal_term():
    """Yaw only (no mount): cov[0, 0] is exactly the sum of the named terms; on a barrel lens the
    lens-bow term is there, and a real camera's focal term grows with the yaw (none for an exact
    calibration)."""
    camera = lens_camera("plumb_bob")
    mount = CameraMount(height_m=0.32, pitch_rad=math.radians(4.0))
    renderer = CorridorRenderer(CorridorWorld.generate(Corridor(2.0, 2.5), length_m=60.0, seed=1), camera)
    focal_std = []
    for yaw_deg in (0.0, 20.0):
        image = renderer.render(10.0, 0.1, math.radians(yaw_deg), mount)
        real = VisionPipeline(camera, None, None).measure(image)
        exact = VisionPipeline(camera, None, None, uncertainty=EXACT_CALIBRATION).measure(image)
        for measurement in (real, exact):
            assert measurement.ok, measurement.error
            assert sum(measurement.yaw_var_terms.values()) == pytest.approx(measurement.cov[0, 0], rel=1e-9)
        assert exact.yaw_var_terms["focal length"] == 0.0 and exact.yaw_var_terms["principal point"] == 0.0
        assert real.yaw_var_terms["lens bow"] > 0.0
        focal_std.append(math.sqrt(real.yaw_var_terms["focal length"]))
    assert focal_std[0] < math.radians(0.01)
    assert focal_std[1] == pytest.approx(0.015 * math.sin(math.radians(20)) * math.cos(math.radians(20)), rel=0.05)
