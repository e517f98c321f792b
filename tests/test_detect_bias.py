"""calib.detect: the analytic perspective (eccentricity) bias of dot centres."""

import numpy as np
import pytest

from calib.detect import (apply_homography, detect_dots, ellipse_centres_px, ellipse_to_conic,
                          perspective_bias_px)
from helpers_detect import R_CAM_OBJ_FRONTAL, camera_homography, render_coverage, rot_x, shade


def tilted_h(tilt_deg=50.0):
    """A 50 degree tilted close-up: a 6 mm dot at the origin is ~15 px in radius at (70, 60)."""
    R = rot_x(np.radians(tilt_deg)) @ R_CAM_OBJ_FRONTAL
    return camera_homography(150.0, (70.0, 60.0), R, [0.0, 0.0, 60.0])


def conic_centre_numeric(H, c, r):
    """Centre of the image conic C' = H^-T C H^-1 of the circle, from its 2x2 block."""
    C = np.array([[1.0, 0, -c[0]], [0, 1.0, -c[1]], [-c[0], -c[1], c[0] ** 2 + c[1] ** 2 - r ** 2]])
    Hi = np.linalg.inv(H)
    Ci = Hi.T @ C @ Hi
    return -np.linalg.solve(Ci[:2, :2], Ci[:2, 2])


def test_closed_form_matches_the_conic():
    rng = np.random.default_rng(3)
    H = tilted_h()
    centres = rng.uniform(-20, 20, (10, 2))
    expected = np.array([conic_centre_numeric(H, c, 4.0) for c in centres])
    # both are exact; the difference is float rounding of O(100 px) numbers
    np.testing.assert_allclose(ellipse_centres_px(H, centres, 4.0), expected, atol=1e-9)


def test_ellipse_centre_is_the_centroid_of_the_projected_disc():
    """Sample the disc densely, map the samples through H and weigh each by its image area
    (|det J| of the homography): the image-area centroid is the ellipse centre, not H(centre)."""
    H = tilted_h()
    c, r = np.array([3.0, -2.0]), 6.0
    n = 600
    g = (np.arange(n) + 0.5) / n * 2 - 1
    x, y = np.meshgrid(g * r, g * r)
    inside = x ** 2 + y ** 2 <= r ** 2
    xy = np.c_[x[inside], y[inside]] + c
    w = xy @ H[2, :2] + H[2, 2]
    jac = np.linalg.det(H) / w ** 3  # image area element of a plane homography per object area
    uv = apply_homography(H, xy)
    centroid = (uv * jac[:, None]).sum(axis=0) / jac.sum()
    # midpoint quadrature on a 600 x 600 grid over a 12 mm disc: ~1e-4 px
    np.testing.assert_allclose(ellipse_centres_px(H, [c], r)[0], centroid, atol=1e-3)


def test_affine_view_has_no_bias():
    H = np.array([[3.0, 0.4, 50.0], [-0.2, 2.5, 40.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(perspective_bias_px(H, [[1.0, 2.0], [-5.0, 3.0]], 2.0), 0.0,
                               atol=1e-12)


def test_detected_centre_is_the_ellipse_centre_and_correction_recovers_the_projection():
    H = tilted_h()
    c, r = np.array([0.0, 0.0]), 6.0
    cov = render_coverage(H, [c], r, (120, 140))
    dots = detect_dots(shade(cov, as_uint8=False))
    assert len(dots) == 1
    bias = perspective_bias_px(H, [c], r)[0]
    assert np.linalg.norm(bias) > 0.5  # a strongly tilted, big dot: the bias is 0.74 px here
    # the detector measures the area centroid = ellipse centre (0.02 px as for the frontal dot)
    np.testing.assert_allclose(dots.centres_uv[0], ellipse_centres_px(H, [c], r)[0], atol=0.02)
    corrected = dots.centres_uv[0] - bias
    np.testing.assert_allclose(corrected, apply_homography(H, [c])[0], atol=0.02)
    # the measured ellipse is the image conic: same axes (moments: < 0.06 px long) and angle
    Hi = np.linalg.inv(H)
    C = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, -r ** 2]])
    Ci = Hi.T @ C @ Hi
    Cm = ellipse_to_conic(dots.ellipses[0])
    A_true, A_meas = Ci[:2, :2] / -(Ci[2, 2] - Ci[:2, 2] @ np.linalg.solve(Ci[:2, :2], Ci[:2, 2])), \
        Cm[:2, :2]
    np.testing.assert_allclose(np.linalg.eigvalsh(A_meas) ** -0.5, np.linalg.eigvalsh(A_true) ** -0.5,
                               atol=0.07)


def test_ellipse_to_conic_boundary():
    e = (10.0, 20.0, 5.0, 2.0, 30.0)
    C = ellipse_to_conic(e)
    t = np.radians(30.0)
    for s in np.linspace(0, 2 * np.pi, 7):
        p = np.array([10 + 5 * np.cos(s) * np.cos(t) - 2 * np.sin(s) * np.sin(t),
                      20 + 5 * np.cos(s) * np.sin(t) + 2 * np.sin(s) * np.cos(t), 1.0])
        assert abs(p @ C @ p) < 1e-12
    assert np.array([10.0, 20.0, 1.0]) @ C @ np.array([10.0, 20.0, 1.0]) == -1.0


def test_circle_across_the_vanishing_line_is_nan():
    H = tilted_h(80.0)
    h_xy, h_z = H[2, :2], H[2, 2]
    on_vanishing_line = -h_z * h_xy / (h_xy @ h_xy)  # s = h_xy . c + h_z = 0
    out = ellipse_centres_px(H, [[0.0, 0.0], on_vanishing_line], 5.0)
    assert np.all(np.isfinite(out[0])) and np.all(np.isnan(out[1]))


@pytest.mark.parametrize("H, centres, radius, match", [
    (np.eye(2), [[0.0, 0.0]], 1.0, r"\(3, 3\)"),
    (np.eye(3), [0.0, 0.0], 1.0, r"\(N, 2\)"),
    (np.eye(3), [[0.0, 0.0]], -1.0, "radius"),
    (np.full((3, 3), np.nan), [[0.0, 0.0]], 1.0, "finite"),
])
def test_bad_input(H, centres, radius, match):
    with pytest.raises(ValueError, match=match):
        perspective_bias_px(H, centres, radius)
