"""Oliensis--Werman uncalibrated variant (section 4) on seeded synthetic perspective sequences."""

import numpy as np
import pytest

from helpers_factorization import perspective_scene
from reconstruct.scan.factorization import oliensis_werman as ow
from reconstruct.scan.factorization import oliensis_werman_projective as owp


def pixel_sequence(seed, sigma_px=0.0, **scene):
    """The calibrated scene of test_factor_oliensis_werman seen by cameras of focal length
    900..1100 px (aspect 1.02, principal point (320, 240)) that change from image to image, with
    Gaussian pixel noise. Returns point pixels (n, m, 2), segment endpoints (n, l, 2, 2), the
    truth dict and the K of each image."""
    q, seg, truth = perspective_scene(seed, **scene)
    rng = np.random.default_rng(seed + 1000)
    f = rng.uniform(900, 1100, len(q))
    Ks = np.array([[[fi, 0, 320.0], [0, 1.02 * fi, 240.0], [0, 0, 1]] for fi in f])
    scale = np.stack([Ks[:, 0, 0], Ks[:, 1, 1]], -1)
    uv = q * scale[:, None] + [320.0, 240.0]
    seg_uv = seg * scale[:, None, None] + [320.0, 240.0]
    return (uv + rng.normal(0, sigma_px, uv.shape),
            seg_uv + rng.normal(0, sigma_px, seg_uv.shape), truth, Ks)


def projective_errors(res, truth, K0, uv0, seg_uv0=None):
    """Errors up to the ambiguity: the fractional error of Z after fitting
    ``inverse_depth ~ d / Z + a u + b v + c`` (median over points), the same for the lines'
    inverse depths ``-B.(u, v, 1)`` at the reference endpoints (same fit), and the mean angle
    (degrees) between each ``t_uv[i]`` and ``K_0 T_i`` (the epipole; known only up to scale)."""
    zt = 1 / truth["Q"][:, 2]
    A = np.column_stack([zt, ow.homogeneous(uv0)])
    coef = np.linalg.lstsq(A, res.inverse_depth, rcond=None)[0]
    out = {"Z": np.median(np.abs(res.inverse_depth - A @ coef) / np.abs(coef[0] * zt))}
    if seg_uv0 is not None:
        ends = ow.homogeneous(seg_uv0)  # (l, 2, 3)
        z_line = 1 / np.stack([truth["L1"][:, 2], truth["L2"][:, 2]], 1)
        z_est = -np.einsum("li,lei->le", res.line_B_uv, ends)
        out["Z_lines"] = np.median(np.abs(z_est - coef[0] * z_line - ends @ coef[1:])
                                   / np.abs(coef[0] * z_line))
    t_true = truth["T"][1:] @ K0.T
    t = res.t_uv[1:] * np.sign(np.sum(res.t_uv[1:] * t_true, 1))[:, None]
    ang = np.arctan2(np.linalg.norm(np.cross(t, t_true), axis=1), np.sum(t * t_true, 1))
    out["t_deg"] = np.degrees(ang).mean()
    return out


def test_homography_flows_are_the_derivative_of_a_homography():
    # central differences (step 1e-6) of the image of (I + eps E_k)(q; 1): truncation ~1e-12
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.4, 0.4, (5, 2))
    flows = owp.homography_flows(q)
    eps = 1e-6
    for k, (r, c) in enumerate(owp._HOMOGRAPHY_ENTRIES):
        E = np.zeros((3, 3))
        E[r, c] = eps
        d = (ow.rotate_image_points(np.eye(3) + E, q)
             - ow.rotate_image_points(np.eye(3) - E, q)) / (2 * eps)
        assert np.abs(np.concatenate([d[:, 0], d[:, 1]]) - flows[:, k]).max() < 1e-8


def test_plane_homographies_are_exact_for_a_planar_scene():
    # eq. (11) on points of one plane: the homographies reproduce every image. The alternation
    # converges linearly (200 iterations leave 8e-6 here, 0.008 px at f = 1000 px); the passes of
    # 3.6 re-compensate the homographies, so the final result does not depend on it.
    rng = np.random.default_rng(1)
    q0 = rng.uniform(-0.3, 0.3, (12, 2))
    H_true = np.eye(3) + 0.05 * rng.normal(size=(6, 3, 3))
    H_true[0] = np.eye(3)
    q = np.stack([ow.rotate_image_points(H, q0) for H in H_true])
    H = owp.plane_homographies(q)
    pred = np.stack([ow.rotate_image_points(Hi, q0) for Hi in H])
    assert np.abs(pred - q).max() < 3e-5
    # and the residual falls with the iterations (the guaranteed descent of eq. 11)
    coarse = np.stack([ow.rotate_image_points(Hi, q0) for Hi in owp.plane_homographies(q, 20)])
    assert np.abs(pred - q).max() < 0.5 * np.abs(coarse - q).max()


def test_line_homography_flows_are_the_derivative_of_a_homography():
    # a line moves by (I + eps E)^-T A, rescaled to the gauge A(eps).A = 1; central differences
    # (step 1e-6) of its upper/lower components against the flows
    rng = np.random.default_rng(3)
    A0 = rng.normal(size=(4, 3))
    A0 /= np.linalg.norm(A0, axis=1, keepdims=True)
    w_up, w_lo = np.array([1.0, 2.0, 0.5, 1.5]), np.array([0.3, 1.0, 2.0, 0.7])
    flows = owp.line_homography_flows(A0, w_up, w_lo)
    P_U, P_L = ow.line_frames(A0)
    eps = 1e-6

    def comps(M):
        A = A0 @ np.linalg.inv(M)  # rows (M^-T A)^T
        A = A / np.sum(A * A0, -1, keepdims=True)
        return np.concatenate([w_up * np.sum(A * P_U, -1), w_lo * np.sum(A * P_L, -1)])

    for k, (r, c) in enumerate(owp._HOMOGRAPHY_ENTRIES):
        E = np.zeros((3, 3))
        E[r, c] = eps
        num = (comps(np.eye(3) + E) - comps(np.eye(3) - E)) / (2 * eps)
        assert np.abs(num - flows[:, k]).max() < 1e-8


@pytest.mark.parametrize("lines", [False, True])
@pytest.mark.parametrize("seed", [20, 21])
def test_noise_free_sequence_is_exact_up_to_the_projective_ambiguity(seed, lines):
    uv, seg_uv, truth, Ks = pixel_sequence(seed, n_images=11, n_points=14 if lines else 28,
                                           n_lines=14)
    res = owp.oliensis_werman_projective(uv, seg_uv if lines else None)
    assert res.status == "ok" and res.usable
    e = projective_errors(res, truth, Ks[0], uv[0], seg_uv[0] if lines else None)
    # round-off: the fixed point of 3.6 is exact (measured Z and the lines' Z ~1e-15, epipoles
    # ~1e-13 deg, reprojection ~5e-14 px)
    assert all(v < 1e-9 for v in e.values())
    assert res.reprojection_rms_px < 1e-9
    assert np.allclose(res.homographies[0], np.eye(3)) and np.allclose(res.t_uv[0], 0)
    # the first pass alone is first-order only (measured Z errors 8e-5 to 7e-4 in these scenes)
    first = owp.oliensis_werman_projective(uv, seg_uv if lines else None, max_iterations=1)
    assert projective_errors(first, truth, Ks[0], uv[0])["Z"] > 1e-5


def test_errors_grow_with_noise():
    # 6 sequences per level; measured medians Z 0.00084 / 0.0018 / 0.0042 and epipoles 0.52 /
    # 1.04 / 2.06 deg at 0.25 / 0.5 / 1 px, reprojection RMS 1.13-1.35 sigma. Every measure must
    # grow with the noise, error / noise within a factor 2 of proportional (a linear method at
    # small noise), and the reprojection RMS within 0.9-1.5 sigma (not maximum likelihood).
    med = []
    for sigma_px in (0.25, 0.5, 1.0):
        e = []
        for seed in range(6):
            uv, _, truth, Ks = pixel_sequence(200 + seed, sigma_px, n_images=11, n_points=28)
            res = owp.oliensis_werman_projective(uv)
            assert res.usable
            assert 0.9 < res.reprojection_rms_px / sigma_px < 1.5
            e.append(list(projective_errors(res, truth, Ks[0], uv[0]).values()))
        med.append(np.median(e, axis=0))
    ratio = np.array(med) / np.array([0.25, 0.5, 1.0])[:, None]
    assert np.all(np.diff(np.array(med), axis=0) > 0)
    assert np.all(ratio.max(axis=0) < 2 * ratio.min(axis=0))


def test_coplanar_camera_centres_are_refused():
    for noise in (0.0, 1.0):
        uv, _, _, _ = pixel_sequence(7, noise, planar_centres=True)
        res = owp.oliensis_werman_projective(uv)
        assert not res.usable, (noise, res.status)


def test_bad_inputs_raise():
    uv, seg_uv, _, _ = pixel_sequence(9)
    with pytest.raises(ValueError, match=r"\(n_images, n_points, 2\)"):
        owp.oliensis_werman_projective(uv[..., :1])
    with pytest.raises(ValueError, match="n_images >= 4"):
        owp.oliensis_werman_projective(uv[:3])
    with pytest.raises(ValueError, match="at least 8 points"):
        owp.oliensis_werman_projective(uv[:, :7])
    bad = uv.copy()
    bad[1, 1, 1] = np.inf
    with pytest.raises(ValueError, match="NaN"):
        owp.oliensis_werman_projective(bad)
    with pytest.raises(ValueError, match="max_iterations"):
        owp.oliensis_werman_projective(uv, max_iterations=0)
    with pytest.raises(ValueError, match=r"segments_uv of shape \(8, n_lines, 2, 2\)"):
        owp.oliensis_werman_projective(uv, seg_uv[:5])
    with pytest.raises(ValueError, match="line_weight"):
        owp.oliensis_werman_projective(uv, seg_uv, line_weight=0)
