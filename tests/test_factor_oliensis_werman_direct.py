"""Oliensis--Werman from intensities (section 3.4) on ray-traced images of a textured sphere."""

import numpy as np
import pytest

from reconstruct.scan.factorization import oliensis_werman as ow
from reconstruct.scan.factorization import oliensis_werman_direct as owd
from turntable_sim.small_motion import K_SPHERE, textured_sphere_sequence as sphere_sequence


def direct_errors(res, truth):
    return owd.errors_against_truth(res, truth["T"], truth["R"], truth["zeta"])


def test_intensity_flows_are_the_derivative_of_the_exact_shift():
    # grad I . (exact image of (p; 1)/zeta after T, R - p), by central differences (step 1e-6)
    # in each T_a and omega_a at zero motion, against zeta g_a and Psi_a (eq. 8); and the
    # first-order shifts linear_shifts against the same derivatives
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.4, 0.4, (6, 2))
    zeta = rng.uniform(0.1, 0.2, 6)
    grad = rng.normal(size=(6, 2))
    g, Psi = owd.intensity_flows(p, grad)
    eps = 1e-6
    for a in range(3):
        e = np.zeros((2, 3))
        e[1, a] = eps
        R0 = np.broadcast_to(np.eye(3), (2, 3, 3))

        def m(T, R):
            return np.sum(grad * (owd.exact_positions(p, zeta, T, R)[1] - p), -1)

        num_T = (m(e, R0) - m(-e, R0)) / (2 * eps)
        num_w = (m(np.zeros((2, 3)), ow.rodrigues(e)) - m(np.zeros((2, 3)), ow.rodrigues(-e))) / (
            2 * eps)
        assert np.abs(num_T - zeta * g[:, a]).max() < 1e-8
        assert np.abs(num_w - Psi[:, a]).max() < 1e-8
        d_T = owd.linear_shifts(p, zeta, e, np.zeros((2, 3)))[1]
        d_w = owd.linear_shifts(p, zeta, np.zeros((2, 3)), e)[1]
        assert np.abs(np.sum(grad * d_T, -1) / eps - num_T).max() < 1e-8
        assert np.abs(np.sum(grad * d_w, -1) / eps - num_w).max() < 1e-8


def test_calibrated_gradients_follow_the_camera_matrix():
    # I = a u + b v with u = fx x + s y + cx, v = fy y + cy: I_x = a fx, I_y = a s + b fy
    K = np.array([[300.0, 5.0, 10.0], [0.0, 250.0, 20.0], [0.0, 0.0, 1.0]])
    g = owd.calibrated_gradients(np.array([2.0]), np.array([3.0]), K)
    assert np.allclose(g, [[600.0, 10.0 + 750.0]])


@pytest.mark.parametrize("seed", [0, 1])
def test_noise_free_sequence_is_recovered_to_the_discretisation(seed):
    # shifts of up to 9-12 px (T 0.15 at depth >= 5, rotations ~1.5 deg); measured errors at the
    # fixed point T 1.3-1.8e-3, rotation 0.0025-0.0031 deg, Z 0.9-1.1e-3: the images are sampled
    # and smoothed (1 px), so the warp matches only to ~1e-4 of the signal. Bounds ~3x that.
    images, truth = sphere_sequence(seed, t_max=0.15, rot_deg=1.5)
    res = owd.oliensis_werman_direct(images, K_SPHERE)
    assert res.status == "ok" and res.usable
    e = direct_errors(res, truth)
    assert e["T"] < 5e-3 and e["R_deg"] < 0.01 and e["Z"] < 3e-3
    assert len(res.inverse_depth) > 4000  # most of the 50 % most textured pixels stay
    # the warping iteration is what makes it accurate: the first pass alone is first-order in the
    # shifts (measured T error 0.9 on seed 0)
    first = owd.oliensis_werman_direct(images, K_SPHERE, max_iterations=1)
    first.usable = True
    assert direct_errors(first, truth)["T"] > 20 * e["T"]


def test_errors_grow_with_noise():
    # 2 sequences per level, shifts up to 12-16 px; their mean errors are 0.0015 / 0.025 / 0.080
    # (T), 0.003 / 0.053 / 0.18 deg, 0.0002 / 0.018 / 0.062 (Z) at noise 0, 0.0025, 0.005 (of a
    # texture spanning ~0..1). Each measure must grow with the noise and stay below 15 % (0.4
    # deg), about twice the largest.
    med = []
    for noise in (0.0, 0.0025, 0.005):
        e = []
        for seed in range(2):
            images, truth = sphere_sequence(10 + seed, t_max=0.2, rot_deg=2.0, noise=noise)
            res = owd.oliensis_werman_direct(images, K_SPHERE)
            assert res.usable
            e.append(list(direct_errors(res, truth).values()))
        med.append(np.median(e, axis=0))
    med = np.array(med)
    assert np.all(np.diff(med, axis=0) > 0)
    assert np.all(med[:, [0, 2]] < 0.15) and np.all(med[:, 1] < 0.4)


def test_coplanar_centres_and_too_large_motion_are_refused():
    images, _ = sphere_sequence(0, t_max=0.15, rot_deg=1.5, planar_centres=True)
    res = owd.oliensis_werman_direct(images, K_SPHERE)
    assert not res.usable and res.status in ("inconsistent", "degenerate", "diverged")
    images, _ = sphere_sequence(0, t_max=0.4, rot_deg=4.0)  # shifts up to 34 px
    res = owd.oliensis_werman_direct(images, K_SPHERE)
    assert not res.usable and res.status == "diverged"


def test_bad_inputs_raise():
    images, _ = sphere_sequence(0, n_images=4, size=(30, 40))
    with pytest.raises(ValueError, match=r"\(n_images, height, width\)"):
        owd.oliensis_werman_direct(images[0], K_SPHERE)
    with pytest.raises(ValueError, match="n_images >= 4"):
        owd.oliensis_werman_direct(images[:3], K_SPHERE)
    with pytest.raises(ValueError, match="upper triangular"):
        owd.oliensis_werman_direct(images, K_SPHERE.T)
    with pytest.raises(ValueError, match="mask of shape"):
        owd.oliensis_werman_direct(images, K_SPHERE, mask=np.ones((3, 3), bool))
    with pytest.raises(ValueError, match="no pixel"):
        owd.oliensis_werman_direct(images, K_SPHERE, mask=np.zeros((30, 40), bool))
    bad = images.copy()
    bad[1, 2, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        owd.oliensis_werman_direct(bad, K_SPHERE)
    with pytest.raises(ValueError, match="gradient_fraction"):
        owd.oliensis_werman_direct(images, K_SPHERE, gradient_fraction=0)
    with pytest.raises(ValueError, match="smoothing_px"):
        owd.oliensis_werman_direct(images, K_SPHERE, smoothing_px=-1)


def tracked_points(truth, seed, n_points, sigma_px, K=K_SPHERE):
    """Calibrated tracks (n_images, n_points, 2) of sphere points seen at random reference pixels,
    with Gaussian noise of sigma_px pixels."""
    rng = np.random.default_rng(seed)
    h, w = truth["zeta"].shape
    u, v = rng.integers(10, w - 10, n_points), rng.integers(10, h - 10, n_points)
    p = np.linalg.solve(K, ow.homogeneous(np.stack([u, v], -1).astype(float)).T).T[:, :2]
    xy = owd.exact_positions(p, truth["zeta"][v, u], truth["T"], truth["R"])
    return xy + rng.normal(0, sigma_px / K[0, 0], xy.shape), 1 / truth["zeta"][v, u]


def test_points_and_intensities_together():
    # section 3.5's D = [S, w_I Delta]. Noise-free, both parts agree with the truth, so the joint
    # fixed point has the intensities' discretisation error (measured T 1.8e-3, rotation 0.003
    # deg, Z 1.1e-3) and the points' depths match to the same order (measured 1.1e-3); bounds ~3x
    images, truth = sphere_sequence(0, t_max=0.15, rot_deg=1.5)
    xy, Z_pts = tracked_points(truth, 1, 30, 0.0)
    res = owd.oliensis_werman_direct(images, K_SPHERE, points_xy=xy, intensity_weight=1.0)
    assert res.status == "ok"
    e = direct_errors(res, truth)
    assert e["T"] < 5e-3 and e["R_deg"] < 0.01 and e["Z"] < 3e-3
    s = np.sum(truth["T"][1:] * res.c_cam_in_ref[1:]) / np.sum(res.c_cam_in_ref[1:] ** 2)
    assert np.median(np.abs(s * res.points[:, 2] - Z_pts) / Z_pts) < 3e-3
    with pytest.raises(ValueError, match="points_xy of shape"):
        owd.oliensis_werman_direct(images, K_SPHERE, points_xy=xy[:3])
    with pytest.raises(ValueError, match="intensity_weight"):
        owd.oliensis_werman_direct(images, K_SPHERE, points_xy=xy, intensity_weight=0)
