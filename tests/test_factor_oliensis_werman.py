"""Oliensis--Werman point and line factorisation against seeded synthetic perspective sequences."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers_factorization import perspective_scene
from reconstruct.scan.factorization import oliensis_werman as ow


def true_B(L1, L2):
    """``B`` with ``B.A = 0`` and ``B.Q = -1`` on the line through L1, L2 (section 2)."""
    A = np.cross(L1, L2)
    n = np.cross(L2 - L1, A)  # normal of the plane through the line orthogonal to A
    return -n / np.sum(n * L1, axis=1, keepdims=True)


def errors(res, truth):
    """Section 5's measures after fixing the global scale on the translations: mean fractional
    errors of B, T, Z and the mean rotation error in degrees."""
    T, Th = truth["T"][1:], res.c_cam_in_ref[1:]
    s = np.sum(Th * T) / np.sum(Th * Th)
    out = {"T": np.mean(np.linalg.norm(s * Th - T, axis=1) / np.linalg.norm(T, axis=1))}
    dR = np.einsum("fji,fjk->fik", res.R_cam_ref[1:], truth["R"][1:])
    out["R_deg"] = np.degrees(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec(), axis=1)).mean()
    if len(res.points):
        Z = truth["Q"][:, 2]
        out["Z"] = np.mean(np.abs(s * res.points[:, 2] - Z) / Z)
    if len(res.line_B):
        Bt = true_B(truth["L1"], truth["L2"])
        out["B"] = np.mean(np.linalg.norm(res.line_B / s - Bt, axis=1) / np.linalg.norm(Bt, axis=1))
    return out


# ------------------------------------------------------------------------------------------------
# building blocks
# ------------------------------------------------------------------------------------------------
def test_householder_annihilator_is_orthonormal_and_kills_the_flows():
    rng = np.random.default_rng(0)
    Psi = rng.normal(size=(20, 3))
    vs = ow.householder_annihilator(Psi)
    H = ow.apply_H(vs, np.eye(20))
    assert H.shape == (17, 20)
    assert np.abs(H @ Psi).max() < 1e-13  # round-off
    assert np.abs(H @ H.T - np.eye(17)).max() < 1e-13
    Y = rng.normal(size=(17, 2))
    assert np.abs(ow.apply_Ht(vs, Y) - H.T @ Y).max() < 1e-13


def test_c_square_roots():
    n = 6
    C = np.eye(n) + np.ones((n, n))
    Cm = ow.c_inverse_sqrt(n)
    assert np.abs(Cm @ C @ Cm - np.eye(n)).max() < 1e-13  # round-off
    assert np.abs(ow.c_sqrt(n) @ ow.c_sqrt(n) - C).max() < 1e-13


def test_rotational_flows_are_the_derivative_of_rotation():
    # central differences of R(eps e_a) * q against r^(a)(q); step 1e-6 leaves truncation
    # ~1e-12 and round-off ~1e-10
    rng = np.random.default_rng(1)
    q = rng.uniform(-0.4, 0.4, (5, 2))
    r = ow.point_rotational_flows(q)
    eps = 1e-6
    for a in range(3):
        w = np.zeros((1, 3))
        w[0, a] = eps
        num = (ow.rotate_image_points(ow.rodrigues(w)[0], q)
               - ow.rotate_image_points(ow.rodrigues(-w)[0], q)) / (2 * eps)
        assert np.abs(num - r[a]).max() < 1e-8


def test_translational_flows_are_the_derivative_of_the_exact_shifts():
    # points: s(T) = Z^-1 (q T_z - T_xy) / (1 - Z^-1 T_z); lines: A(T) ~ A - B (T.A)/(1 + T.B)
    # rescaled so A(T).A = 1. Central differences (step 1e-6) against Phi (section 3.2, 3.3).
    rng = np.random.default_rng(2)
    Q = np.column_stack([rng.uniform(-3, 3, (4, 2)), rng.uniform(8, 12, 4)])
    L1, L2 = Q[:2], Q[2:]
    A0 = np.cross(L1, L2)
    A0 /= np.linalg.norm(A0, axis=1, keepdims=True)
    B = true_B(L1, L2)
    q0, zeta = Q[:, :2] / Q[:, 2:], 1 / Q[:, 2]
    w_up, w_lo = np.array([2.0, 0.5]), np.array([0.3, 1.5])
    Phi = ow._translational_flows(q0, A0, zeta, B, w_up, w_lo)
    P_U, P_L = ow.line_frames(A0)
    eps = 1e-6

    def shifts(T):
        P = Q - T
        s = P[:, :2] / P[:, 2:] - q0
        A = A0 - B * (A0 @ T)[:, None] / (1 + B @ T)[:, None]
        dA = A / np.sum(A * A0, -1, keepdims=True) - A0
        return np.concatenate([s[:, 0], s[:, 1], w_up * np.sum(dA * P_U, -1),
                               w_lo * np.sum(dA * P_L, -1)])

    for a in range(3):
        T = np.zeros(3)
        T[a] = eps
        assert np.abs((shifts(T) - shifts(-T)) / (2 * eps) - Phi[:, a]).max() < 1e-8


def test_line_rotational_flows_are_the_derivative_of_rotation():
    rng = np.random.default_rng(3)
    A0 = rng.normal(size=(3, 3))
    A0 /= np.linalg.norm(A0, axis=1, keepdims=True)
    w_up, w_lo = np.ones(3), np.ones(3)
    Psi = ow._rotational_flows(np.zeros((0, 2)), A0, w_up, w_lo)
    P_U, P_L = ow.line_frames(A0)
    eps = 1e-6
    for a in range(3):
        w = np.zeros((1, 3))
        w[0, a] = eps
        d = (A0 @ ow.rodrigues(w)[0].T - A0 @ ow.rodrigues(-w)[0].T) / (2 * eps)
        num = np.concatenate([np.sum(d * P_U, -1), np.sum(d * P_L, -1)])
        assert np.abs(num - Psi[:, a]).max() < 1e-8  # central differences, step 1e-6


def test_procrustes_recovers_pure_rotations():
    q, seg, truth = perspective_scene(4, t_max=0.0)
    R = ow.initial_rotations(q, ow.segment_normals(seg), 1.0)
    assert np.abs(R - truth["R"]).max() < 1e-12  # exact without translation (round-off)


# ------------------------------------------------------------------------------------------------
# the whole algorithm
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("bas_relief", [False, True])
@pytest.mark.parametrize("kind", ["points", "lines", "both"])
def test_noise_free_reconstruction_is_exact(kind, bas_relief):
    q, seg, truth = perspective_scene(5)
    res = ow.oliensis_werman(None if kind == "lines" else q, None if kind == "points" else seg,
                             bas_relief=bas_relief)
    assert res.status == "ok" and res.usable
    # round-off: the fixed point of 3.6 is the exact solution, reached to ~1e-13
    assert all(v < 1e-9 for v in errors(res, truth).values())
    assert np.allclose(res.R_cam_ref[0], np.eye(3)) and np.allclose(res.c_cam_in_ref[0], 0)
    if kind != "points":
        # the 3D lines: points on them satisfy A.Q = 0 and B.Q = -1
        assert np.abs(np.sum(res.line_points * res.line_A, -1)).max() < 1e-12
        assert np.abs(np.sum(res.line_points * res.line_B, -1) + 1).max() < 1e-12
        # the reference endpoints back-projected: the true 3D endpoints, up to the global scale
        s = np.linalg.norm(truth["T"][1:]) / np.linalg.norm(res.c_cam_in_ref[1:])
        ends = np.stack([truth["L1"], truth["L2"]], axis=1)
        assert np.abs(s * res.segment_endpoints - ends).max() < 1e-9  # round-off, depths ~10


def test_first_pass_alone_is_only_first_order():
    # without the iteration of 3.6 the small-motion approximation leaves errors of O(T/Z)
    q, seg, truth = perspective_scene(6)
    e1 = errors(ow.oliensis_werman(q, seg, max_iterations=1), truth)
    assert e1["T"] > 1e-3


def test_errors_grow_smoothly_with_noise_and_residual_is_of_noise_size():
    sigmas = [2.5e-4, 5e-4, 1e-3]
    mean_err, rms = [], []
    for sigma in sigmas:
        e, r = [], []
        for seed in range(6):
            q, seg, truth = perspective_scene(100 + seed, sigma=sigma)
            res = ow.oliensis_werman(q, seg)
            assert res.usable
            e.append(list(errors(res, truth).values()))
            p = np.einsum("fij,fpj->fpi", res.R_cam_ref,
                          res.points[None] - res.c_cam_in_ref[:, None])
            r.append(np.sqrt(np.mean((p[..., :2] / p[..., 2:] - q) ** 2)))
        mean_err.append(np.median(e, axis=0))
        rms.append(np.mean(r))
    ratio = np.array(mean_err) / np.array(sigmas)[:, None]
    # errors proportional to the noise (a linear method at small noise): every measure's
    # error / sigma within 40 % of its median over the three levels (6 draws per level)
    assert np.all(np.abs(ratio / np.median(ratio, axis=0) - 1) < 0.4)
    # point reprojection RMS: a maximum-likelihood fit would leave sqrt(1 - params/obs) sigma
    # = 0.85 sigma here; this (non-ML) method leaves ~1.2 sigma in this scene. Bounds 0.85-1.6.
    assert np.all((np.array(rms) / sigmas > 0.85) & (np.array(rms) / sigmas < 1.6))


def test_bas_relief_offset_recovers_a_planted_offset():
    # noise-free shifts at the true motion explain the true structure exactly; offsetting it by
    # c0 (1/Q_z + c0, B - c0 z off A) must be undone, c = -c0, to round-off
    q, seg, truth = perspective_scene(10)
    A = ow.segment_normals(seg)
    zeta = 1 / truth["Q"][:, 2]
    B = true_B(truth["L1"], truth["L2"])
    w_up, w_lo, _ = ow.line_weights(seg[0])
    D = ow._shift_matrix(q, A, truth["R"], zeta, B, truth["T"], w_up, w_lo)
    Psi = ow._rotational_flows(q[0], A[0], w_up, w_lo)
    z_off = np.array([0.0, 0.0, 1.0]) - A[0][:, 2:] * A[0]
    Phi_offset = ow._translational_flows(q[0], A[0], np.ones_like(zeta), -z_off, w_up, w_lo)
    c0 = 0.1 * zeta.mean()
    Phi = ow._translational_flows(q[0], A[0], zeta + c0, B - c0 * z_off, w_up, w_lo)
    c = ow.bas_relief_offset(D, Phi, Phi_offset, Psi)
    assert abs(c + c0) < 1e-10 * zeta.mean()  # round-off of the Gauss-Newton steps
    # on a line, B.(x, y, 1) = -1/Z: the offset moves it by -c0, as the points' 1/Q_z by +c0
    p = ow.homogeneous(seg[0, :, 0])
    assert np.allclose(np.sum(z_off * p, -1), 1.0) and np.abs(np.sum(z_off * A[0], -1)).max() < 1e-15
    with pytest.raises(ValueError, match="expected D"):
        ow.bas_relief_offset(D[:, 1:], Phi, Phi_offset, Psi)


def test_bas_relief_recomputation_reduces_the_errors():
    # end of 3.6: the common offset of the structure is the component noise corrupts most (it is
    # ~5-15x the rest of the error in 1/Z at 1 px). Recomputing it roughly halves the error in Z,
    # and (less) improves B, T and the rotations. 12 sequences at 1 px, 14 points + 14 lines.
    ratios = []
    for seed in range(12):
        q, seg, truth = perspective_scene(300 + seed, n_images=11, n_points=14, n_lines=14,
                                          sigma=1e-3)
        e0 = errors(ow.oliensis_werman(q, seg), truth)
        res = ow.oliensis_werman(q, seg, bas_relief=True)
        assert res.usable
        e1 = errors(res, truth)
        ratios.append([e1[k] / e0[k] for k in ("Z", "B", "T", "R_deg")])
    median = np.median(ratios, axis=0)
    # these 12 sequences give median ratios 0.37 (Z), 0.82 (B), 0.92 (T), 0.83 (rotation); the
    # bounds leave room for other seeds (12 other draws with 28 points: 0.47, 0.78, 0.92, 0.84)
    # and each is strictly below "no change"
    assert median[0] < 0.7 and median[1] < 0.95 and np.all(median[2:] < 1.0)


def test_coplanar_camera_centres_are_degenerate():
    q, seg, _ = perspective_scene(7, planar_centres=True)
    res = ow.oliensis_werman(q, seg)
    assert res.status == "degenerate" and not res.usable


def test_noise_free_coplanar_centres_are_not_a_confident_answer():
    # without noise the rank gap of D_CH does not show the degeneracy (second-order terms give
    # sig[2] >> sig[3] = 0) and the iteration settles on a wrong structure; its reprojection
    # misfit, far above the (zero) noise of the shift matrix, gives it away
    q, seg, _ = perspective_scene(1, planar_centres=True)
    res = ow.oliensis_werman(q)
    assert res.status == "inconsistent" and not res.usable
    assert res.reprojection_rms > 3 * res.noise_rms and "coplanar" in res.message


def test_turntable_sphere_is_refused_not_answered_wrongly():
    # szeliski93-sphere on the turntable: ~0.1 rad field of view, camera centres on a circle (one
    # plane). Noise-free, the iteration used to end "ok" with half the points behind the camera.
    from turntable_sim.presets import simulate
    sim = simulate("object", "szeliski93-sphere", tracks_only=True, frames=8, step_deg=4.0,
                   noise=0.0, seed=0)
    t, K = sim.tracks, np.asarray(sim.truth["K"])
    n_frames, n_points = int(t[:, 0].max()) + 1, int(t[:, 1].max()) + 1
    uv = np.full((n_frames, n_points, 2), np.nan)
    uv[t[:, 0].astype(int), t[:, 1].astype(int)] = t[:, 2:4]
    xy = (uv - K[:2, 2]) / K[0, 0]
    res = ow.oliensis_werman(points_xy=xy)
    assert res.status == "behind_camera" and not res.usable
    assert "behind a camera" in res.message and "coplanar" in res.message
    # the structure it would have returned is genuinely wrong: mixed-sign depths
    assert np.mean(res.points[:, 2] < 0) > 0.25


def test_large_motion_is_reported():
    q, seg, _ = perspective_scene(8, t_max=7.0)  # |T| / Z_min up to ~1.5
    res = ow.oliensis_werman(q, seg)
    assert res.status != "ok" and not res.usable


def test_bad_inputs_raise():
    q, seg, _ = perspective_scene(9)
    with pytest.raises(ValueError, match="neither"):
        ow.oliensis_werman()
    with pytest.raises(ValueError, match=r"\(n_images, n_points, 2\)"):
        ow.oliensis_werman(q[..., :1])
    with pytest.raises(ValueError, match=r"\(n_images, n_lines, 2, 2\)"):
        ow.oliensis_werman(q, seg[:, :, 0])
    with pytest.raises(ValueError, match="n_images >= 4"):
        ow.oliensis_werman(q[:3])
    with pytest.raises(ValueError, match="points_xy has 8 images"):
        ow.oliensis_werman(q, seg[:5])
    with pytest.raises(ValueError, match="at least 4 features"):
        ow.oliensis_werman(q[:, :3])
    bad = q.copy()
    bad[2, 3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ow.oliensis_werman(bad)
    with pytest.raises(ValueError, match="max_iterations"):
        ow.oliensis_werman(q, max_iterations=0)
    with pytest.raises(ValueError, match="line_weight"):
        ow.oliensis_werman(q, seg, line_weight=0)
