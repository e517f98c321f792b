"""calib.detect: sub-pixel dot centres on exact renderings, bad input, degenerate input."""

import numpy as np
import pytest

from calib.detect import Dots, conical_template, detect_dots
from helpers_detect import intensity_centroid, render_coverage, shade
from turntable_sim.presets import simulate


def one_dot(u, v, radius_px, shape=(64, 64)):
    H = np.array([[1.0, 0, u], [0, 1.0, v], [0, 0, 1]])
    return render_coverage(H, [[0.0, 0.0]], radius_px, shape)


@pytest.mark.parametrize("u, v, radius", [(30.37, 28.81, 8.3), (31.0, 32.0, 4.0), (29.5, 30.25, 12.7),
                                          (33.11, 27.93, 3.2)])
def test_single_dot_zero_noise_hits_the_intensity_centroid(u, v, radius):
    cov = one_dot(u, v, radius)
    dots = detect_dots(shade(cov, as_uint8=False))
    assert len(dots) == 1 and dots.status == "ok"
    # brief: within 0.02 px of the true intensity centroid (at zero noise we reach ~1e-6 px)
    np.testing.assert_allclose(dots.centres_uv[0], intensity_centroid(cov), atol=0.02)
    # the intensity centroid itself is the disc centre up to the 1/16 px supersampling
    np.testing.assert_allclose(dots.centres_uv[0], [u, v], atol=0.01)
    # area = summed coverage = pi r^2 (edge pixels' coverage is exact up to the supersampling)
    assert dots.areas_px[0] == pytest.approx(np.pi * radius ** 2, rel=0.01)
    # moments about pixel centres make the axes of a pixelated disc up to ~0.06 px too long
    np.testing.assert_allclose(dots.ellipses[0, 2:4], radius, atol=0.07)


def test_uint8_colour_and_float_agree():
    cov = one_dot(30.37, 28.81, 8.3)
    img8 = shade(cov)
    bgr = np.repeat(img8[:, :, None], 3, axis=2)
    a, b = detect_dots(img8), detect_dots(bgr)
    np.testing.assert_allclose(a.centres_uv, b.centres_uv, atol=1e-9)  # same grey levels
    # uint8 rounding of a 190-level step moves the centroid by well under 0.01 px
    np.testing.assert_allclose(a.centres_uv[0], intensity_centroid(cov), atol=0.01)


def test_centroid_noise_matches_linear_prediction():
    """Seeded: 200 noisy renderings. The error is unbiased and its standard deviation matches the
    linearised estimator: d centre / d coverage_i = (u_i - centre) / area, with the coverage noise
    sigma / (kappa b) and, where the coverage is clipped at 0 or 1, only the unclipped half of the
    noise (variance factor 1/2 - 1/(2 pi))."""
    u, v, radius, white, black, sigma = 30.37, 28.81, 8.0, 220.0, 30.0, 5.0
    cov = one_dot(u, v, radius)
    truth = intensity_centroid(cov)
    errors = np.array([detect_dots(shade(cov, white=white, black=black, noise=sigma, seed=s,
                                         as_uint8=False)).centres_uv[0] - truth
                       for s in range(200)])
    std = errors.std(axis=0)
    assert np.all(np.abs(errors.mean(axis=0)) < 3 * std / np.sqrt(200))  # unbiased at 3 sigma
    kappa = (white - black) / white
    sigma_cov = sigma / (kappa * white)
    vv, uu = np.mgrid[0:64, 0:64]
    margin = 3  # the detector's support margin: 2 px + the default 1 px blur margin
    support = np.hypot(uu - u, vv - v) <= radius + margin
    var_factor = np.where((cov > 0) & (cov < 1), 1.0, 0.5 - 1 / (2 * np.pi))[support]
    du, dv = (uu - truth[0])[support], (vv - truth[1])[support]
    area = cov.sum()
    predicted = sigma_cov * np.sqrt([np.sum(var_factor * du ** 2), np.sum(var_factor * dv ** 2)]) / area
    # 200 draws estimate a std to ~5 %; the disc-shaped support is an approximation of the
    # detector's dilated blob: allow 20 %
    np.testing.assert_allclose(std, predicted, rtol=0.2)


@pytest.mark.parametrize("blur_px", [0.0, 1.0])
def test_illumination_gradient_and_blur(blur_px):
    """A 30 % illumination change over 64 px (a gradient 5x steeper than 30 % across a 640 px
    image) with mild blur. Normalising by the local background cancels a multiplicative gradient;
    what remains is ~ blur_sigma^2 * |grad L| / L, below 0.01 px here."""
    u, v, radius = 30.37, 28.81, 8.0
    cov = one_dot(u, v, radius)
    dots = detect_dots(shade(cov, gradient=(0.3, -0.2), blur_px=blur_px, as_uint8=False))
    np.testing.assert_allclose(dots.centres_uv[0], [u, v], atol=0.01)


def test_template_is_zero_mean_and_normalised():
    t = conical_template(6.0)
    assert abs(t.sum()) < 1e-12  # flat regions (and linear ramps, by symmetry) give no response
    k = t.shape[0] // 2
    y, x = np.mgrid[-k:k + 1, -k:k + 1]
    assert -(t * (np.hypot(x, y) <= 6.0)).sum() == pytest.approx(1.0)  # the ideal dot responds 1
    assert t[k, k] == t.min() < 0  # the centre weighs least, as in the paper


def test_size_gating():
    cov = one_dot(30.0, 30.0, 8.0)
    img = shade(cov, as_uint8=False)
    assert len(detect_dots(img, radius_range_px=(2.0, 4.0))) == 0  # too large for this range
    assert len(detect_dots(img, radius_range_px=(15.0, 20.0))) == 0  # too small
    assert len(detect_dots(img, radius_range_px=(6.0, 10.0))) == 1


def test_search_neighbourhood():
    cov = one_dot(30.0, 30.0, 6.0)
    img = shade(cov, as_uint8=False)
    assert len(detect_dots(img, near_uv=[[33.0, 29.0]], near_radius_px=5.0)) == 1
    assert len(detect_dots(img, near_uv=[[5.0, 5.0]], near_radius_px=5.0)) == 0


def test_blank_image_is_degenerate_not_an_error():
    dots = detect_dots(np.full((50, 60), 200, np.uint8))
    assert isinstance(dots, Dots) and len(dots) == 0 and dots.status == "no dots found"
    assert dots.centres_uv.shape == (0, 2) and dots.ellipses.shape == (0, 5)


@pytest.mark.parametrize("image, match", [
    (np.zeros((0, 0), np.uint8), "at least 8 x 8"),
    (np.zeros((5, 40), np.uint8), "at least 8 x 8"),
    (np.zeros((20, 20), bool), "dtype"),
    (np.zeros((20, 20), np.int64), "dtype"),
    (np.zeros((20, 20), complex), "dtype"),
    (np.zeros((20, 20, 2), np.uint8), "shape"),
    (np.zeros((2, 20, 20, 3), np.uint8), "shape"),
    (np.zeros(20, np.uint8), "shape"),
    (np.full((20, 20), np.nan), "NaN"),
    ([[1, 2], [3, 4]], "numpy array"),
])
def test_bad_images_raise(image, match):
    with pytest.raises(ValueError, match=match):
        detect_dots(image)


def test_bad_options_raise():
    img = np.full((20, 20), 100, np.uint8)
    with pytest.raises(ValueError, match="radius_range_px"):
        detect_dots(img, radius_range_px=(5.0, 2.0))
    with pytest.raises(ValueError, match="radius_range_px"):
        detect_dots(img, radius_range_px=(0.0, 2.0))
    with pytest.raises(ValueError, match="together"):
        detect_dots(img, near_uv=[[1.0, 1.0]])
    with pytest.raises(ValueError, match="min_contrast"):
        detect_dots(img, min_contrast=1.5)
    with pytest.raises(ValueError, match="blur_margin_px"):
        detect_dots(img, blur_margin_px=-1.0)
    with pytest.raises(ValueError, match="near_radius_px"):
        detect_dots(img, near_uv=[[1.0, 1.0]], near_radius_px=0.0)
    with pytest.raises(ValueError, match=r"\(K, 2\)"):
        detect_dots(img, near_uv=[1.0, 1.0], near_radius_px=3.0)


def test_dots_beside_the_sheet_edge_keep_their_centre():
    """The paper's rig (szeliski93-calib, frame 0): the sheet's edge is 2.2 px beyond the outer rows'
    dots (9.5 mm margin, foreshortened to 0.47), inside their blur tail. Centres against the
    simulator's ellipse centres, per grid row (rows run along u here, so the row mean of the
    v-error is the row-dependent part). The old Voronoi-cut centroid: outer rows -0.048 / +0.036 px,
    a trend of 0.009 px per row, RMS 0.024 px; with the tails against the smooth distance to the
    edge's pixels: -0.007 / -0.009 px, 0.0001 px per row, RMS 0.010 px; with the fitted edge:
    +0.005 / -0.004 px, -0.0006 px per row, RMS 0.0085 px (seed 7; seeds 8 and 9: outer rows
    within 0.0014 px, trend within 0.0004, RMS within 0.0004)."""
    # 16x16 supersampling: the preset's 4x4 adds its own 0.01-0.02 px row pattern (docs/detection.md)
    sim = simulate("grid", "szeliski93-calib", frames=1, image_noise=0.5, seed=7, supersample=16,
                   image_size=(320, 240))  # the grid spans 160 x 80 px: a smaller frame renders faster
    truth = np.array(sim.truth["centroids_px"][0])
    dots = detect_dots(sim.images[0], (2, 40))
    nearest = np.argmin(np.linalg.norm(dots.centres_uv[None] - truth[:, None], axis=2), axis=1)
    err = dots.centres_uv[nearest] - truth
    assert np.max(np.linalg.norm(err, axis=1)) < 0.1  # every dot matched (a miss would be pixels off)
    row_mean_v = err.reshape(7, 7, 2)[..., 1].mean(axis=1)
    # outer rows within 0.02 px (measured 0.005 / 0.004; the Voronoi-cut centroid 0.048 / 0.036)
    assert np.all(np.abs(row_mean_v[[0, 6]]) < 0.02)
    # no trend across the rows, which is what couples into the tilt: |slope| < 0.003 px per row
    # (measured 0.0006; the Voronoi-cut centroid 0.009)
    assert abs(np.polyfit(np.arange(7), row_mean_v, 1)[0]) < 0.003
    # overall RMS below 0.015 px (measured 0.0085; Voronoi cut 0.024; the sensor-noise part is ~0.004)
    assert np.sqrt(np.mean(np.sum(err ** 2, axis=1))) < 0.015


def test_dots_beside_an_oblique_sheet_edge_keep_their_centre():
    """The paper's rig turned 11.25 degrees: the sheet's edges run obliquely to the pixel axes, 2.2 px
    beyond the outer dots (less at the corners). Against the simulator's ellipse centres the outer
    ring of dots (24 of 49, beside an edge or a corner) is as good as the inner 25, which see no
    edge. The smooth distance to the edge's staircase mask (the detector before the fitted erf
    edge) left the ring at RMS 0.0148 / max 0.0308 px (inner max 0.0164); the fitted edge gives
    RMS 0.0105 / max 0.0188 px (seed 7; seeds 8, 9 and a 78.75-degree turn: ring RMS 0.0103-0.0111,
    max 0.017-0.022 against 0.0149-0.0161 and 0.027-0.036 before)."""
    # 16x16 supersampling: the preset's 4x4 adds its own 0.01-0.02 px row pattern (docs/detection.md)
    sim = simulate("grid", "szeliski93-calib", frames=1, start_deg=11.25, image_noise=0.5, seed=7,
                   supersample=16, image_size=(320, 240))
    truth = np.array(sim.truth["centroids_px"][0])
    dots = detect_dots(sim.images[0], (2, 40))
    nearest = np.argmin(np.linalg.norm(dots.centres_uv[None] - truth[:, None], axis=2), axis=1)
    err = np.linalg.norm(dots.centres_uv[nearest] - truth, axis=1).reshape(7, 7)
    ring = np.r_[err[0], err[-1], err[1:-1, 0], err[1:-1, -1]]
    # RMS bound half-way between the fitted edge's 0.0105 and the staircase distance's 0.0148 px
    assert np.sqrt(np.mean(ring ** 2)) < 0.0125
    # worst ring dot below 0.025 px (measured 0.0188; 0.0308 before); the inner dots' worst is
    # 0.0164, the sensor noise and the renderer's pixel aliasing (docs/detection.md)
    assert ring.max() < 0.025
