"""Projective structure recovery (eq. 7, reconstruct.scan.projective): Jacobians with line whitening,
the Euclidean-to-projective start, recovery against the truth after projective alignment, the
convergence claim of figure 13b, and the known-calibration upgrade."""

import numpy as np
import pytest

from helpers_bench import robustness
from reconstruct.geometry.align import align_projective, align_similarity
from reconstruct.geometry.line_align import align_to_lines
from reconstruct.scan.inputs import build_model, segment_problem_inputs
from reconstruct.scan.lines import LineSfmOptions, LineTruth, reconstruct_segments, truth_errors
from reconstruct.scan.starts import flat_start
from reconstruct.geometry.model import dense_jacobian, plus_active
from reconstruct.scan.projective import (absolute_quadric, camera_matrices, euclidean_from_projective,
                                    projective_from_euclidean, projective_model, reconstruct_projective,
                                    upgrade_known_calibration, upgrade_right_angles, vanishing_point)
from reconstruct.geometry.rig import Camera
from reconstruct.features.tracks import Segments, Tracks
from turntable_sim.presets import simulate


def truth_camera(truth):
    K = truth["K"]
    return Camera(K[0][0], (K[0][2], K[1][2]), tuple(truth["q_cam_table"]), tuple(truth["t"]))


def sphere(noise=0.0, seed=1, points=96, step_deg=1.0):
    sim = simulate("object", "szeliski93-sphere", seed=seed, noise=noise, tracks_only=True,
                   points=points, step_deg=step_deg)
    t = sim.tracks
    return Tracks(t[:, 0].astype(int), t[:, 1].astype(int), t[:, 2:4]), sim.truth


def cube_lines(noise=0.0, seed=1, frames=8):
    sim = simulate("lines", "szeliski93-cube-lines", seed=seed, noise=noise, tracks_only=True, frames=frames)
    s = sim.segments
    return Segments(s[:, 0].astype(int), s[:, 1].astype(int), s[:, 2:4], s[:, 4:6]), sim.truth


# Central differences, H = 1e-6 on residuals of O(100) whitened units: rounding ~1e-8, truncation
# ~H^2; 1e-6 of the largest entry separates a right Jacobian from a wrong one.
H = 1e-6


def test_projective_jacobian_with_line_whitening():
    segs, truth = cube_lines(noise=0.3, frames=3)
    inp = segment_problem_inputs(segs, sigma_px=0.3)
    cam = truth_camera(truth)
    model = projective_model(inp, cam)
    res = reconstruct_projective(inp, cam, max_iterations=1)
    p = res.params.copy()
    rng = np.random.default_rng(0)
    p.points += rng.normal(scale=3.0, size=p.points.shape)
    p.frames += 1e-4 * rng.normal(size=p.frames.shape)
    model.point_active, model.frame_active = res.model.point_active, np.ones_like(res.model.frame_active)
    J = dense_jacobian(model, p)
    num = np.zeros_like(J)
    for c in range(J.shape[1]):
        step = np.zeros(J.shape[1])
        step[c] = H
        num[:, c] = (model.evaluate(plus_active(model, p, step), jacobians=False).residuals.ravel()
                     - model.evaluate(plus_active(model, p, -step), jacobians=False).residuals.ravel()) / (2 * H)
    assert np.max(np.abs(J - num)) < 1e-6 * np.max(np.abs(J))


def test_projective_start_reproduces_the_euclidean_projections():
    tracks, truth = sphere(points=20)
    inp = segment_problem_inputs(None, tracks)
    cam = truth_camera(truth)
    e_model = build_model(inp, "turntable", "p1")
    e = flat_start(inp, e_model, cam)
    e.points[...] = np.asarray(truth["points"])[inp.track_ids]
    e.frames[:, 0] = np.radians(np.asarray(truth["angles_deg"])[inp.frame_ids])
    m = projective_model(inp, cam)
    p = m.initial_params(e.points)
    p.frames[...] = projective_from_euclidean(*e_model.cam_from_object(e))
    np.testing.assert_allclose(m.project(p) * cam.f_px + cam.pp, e_model.project(e), atol=1e-9)
    P = camera_matrices(m, p)
    assert np.allclose(P[:, 2, 3], 1.0)          # eq. 7's normalisation P[2, 3] = 1
    with pytest.raises(ValueError, match="t_z = 0"):
        projective_from_euclidean(np.eye(3)[None], np.zeros((1, 3)))


def test_sphere_projective_recovery_and_faster_than_euclidean():
    """Figure 13b's claim at zero noise on the paper's sphere (96 points, 8 frames, 1 degree): from
    the same flat start, projective recovery converges in fewer iterations than free-motion
    Euclidean recovery, and both recover the structure (projective: up to a 3D homography)."""
    tracks, truth = sphere()
    inp = segment_problem_inputs(None, tracks, sigma_px=0.1)
    cam = truth_camera(truth)
    Y = np.asarray(truth["points"])[inp.track_ids]
    pr = reconstruct_projective(inp, cam, max_iterations=100, depth_check=False)
    assert pr.usable, pr.message
    assert align_projective(pr.params.points, Y).rms < 1e-3     # 1e-3 of a sphere of diameter 100
    eu = reconstruct_segments(inp, cam, LineSfmOptions("free", max_iterations=100, depth_check=False))
    assert eu.usable
    assert align_similarity(eu.params.points, Y).rms < 1e-3
    assert pr.iterations < eu.iterations                        # measured 8 vs 34


def test_projective_noise_matches_injected():
    # seed 4 of this setup stalls in a local minimum (rms 18 sigma; docs/lines.md): not used here
    tracks, truth = sphere(noise=0.1, seed=5, step_deg=4.0)
    inp = segment_problem_inputs(None, tracks, sigma_px=0.1)
    pr = reconstruct_projective(inp, truth_camera(truth), max_iterations=100)
    r = pr.model.evaluate(pr.params, jacobians=False).residuals
    n_active = int(pr.model.point_active.sum() + pr.model.frame_active.sum()) - 4   # 4 gauge dof free
    sigma_hat = np.sqrt(np.sum(r ** 2) / (r.size - n_active))
    # 1536 residuals, ~1170 dof: the estimate's relative std is ~2 %; 10 % allows 5 of them
    assert abs(sigma_hat - 1.0) < 0.1


def test_upgrade_with_known_calibration():
    tracks, truth = sphere(step_deg=4.0)
    inp = segment_problem_inputs(None, tracks, sigma_px=0.1)
    cam = truth_camera(truth)
    Y = np.asarray(truth["points"])[inp.track_ids]
    pr = reconstruct_projective(inp, cam, max_iterations=100)
    up = upgrade_known_calibration(pr)
    assert up.status == "ok", up.message
    assert align_similarity(up.points, Y).rms < 1e-3             # exact data: exact metric upgrade
    R = up.R_cam_obj
    np.testing.assert_allclose(np.einsum("jab,jcb->jac", R, R), np.tile(np.eye(3), (len(R), 1, 1)), atol=1e-9)
    refined = euclidean_from_projective(up, inp, cam, truth=LineTruth(points=np.asarray(truth["points"])))
    assert refined.usable
    assert truth_errors(inp, refined.params, LineTruth(points=np.asarray(truth["points"])))["err3d_points"] < 1e-3


def test_upgrade_with_noise_near_euclidean():
    tracks, truth = sphere(noise=0.1, seed=5, step_deg=4.0)
    inp = segment_problem_inputs(None, tracks, sigma_px=0.1)
    cam = truth_camera(truth)
    lt = LineTruth(points=np.asarray(truth["points"]))
    up = upgrade_known_calibration(reconstruct_projective(inp, cam, max_iterations=100))
    assert up.status == "ok"
    refined = euclidean_from_projective(up, inp, cam)
    direct = reconstruct_segments(inp, cam, LineSfmOptions("free", max_iterations=100))
    e_ref = truth_errors(inp, refined.params, lt)["err3d_points"]
    e_dir = truth_errors(inp, direct.params, lt)["err3d_points"]
    # both are the free-motion ML estimate from different starts: the same minimum, to 1 %
    assert abs(e_ref - e_dir) < 0.01 * e_dir + 1e-6
    # within 3x the Cramér-Rao bound of this sphere (free motion, 4 deg, sigma 0.1: 0.54)
    assert e_ref < 3 * robustness.sphere_bound("free", 4.0, 0.1, seed=5)


def test_absolute_quadric_of_transformed_calibrated_cameras():
    rng = np.random.default_rng(7)
    from scipy.spatial.transform import Rotation
    R = Rotation.from_rotvec(0.4 * rng.normal(size=(5, 3))).as_matrix()
    t = rng.normal(size=(5, 3)) + [0, 0, 5]
    G = rng.normal(size=(4, 4))                       # X_proj = G X_euc
    P = np.concatenate([R, t[:, :, None]], axis=2) @ np.linalg.inv(G)
    P *= rng.uniform(0.5, 2.0, size=(5, 1, 1))        # projective cameras have arbitrary scale
    Q = absolute_quadric(P)
    expected = G @ np.diag([1.0, 1.0, 1.0, 0.0]) @ G.T
    np.testing.assert_allclose(Q, expected / np.linalg.norm(expected), atol=1e-9)
    with pytest.raises(ValueError, match=r"\(F, 3, 4\)"):
        absolute_quadric(np.zeros((1, 3, 4)))


# -- upgrade with known right angles ---------------------------------------------------------------

#: the cube preset's edges by direction (segments 0-3 along x, 4-7 along y, 8-11 along z) and
#: the three perpendicular pairs of directions
CUBE_GROUPS = [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10, 11]]
CUBE_RIGHT_ANGLES = [(0, 1), (1, 2), (0, 2)]


def test_vanishing_point_of_parallel_lines():
    rng = np.random.default_rng(3)
    direction = np.array([0.3, -0.5, 0.8, 0.0])
    H4 = rng.normal(size=(4, 4)) + 3 * np.eye(4)         # a projective frame
    a = np.c_[rng.normal(size=(4, 3)) * 10, np.ones(4)]
    ends = np.stack([a, a + 7 * direction], axis=1) @ H4.T
    v = vanishing_point(ends)
    expected = H4 @ direction
    # exact data: the common point of the four lines, to rounding
    assert abs(abs(v @ expected) / np.linalg.norm(expected) - 1) < 1e-12
    with pytest.raises(ValueError, match=r"\(k, 2, 4\)"):
        vanishing_point(ends[:1])


def test_right_angle_upgrade_is_exact_up_to_similarity_with_a_wrong_camera():
    segs, truth = cube_lines()
    cam = truth_camera(truth)
    # the normalising camera is wrong (f 30 % long, principal point 25 px off): only the square
    # pixels and the cube's right angles are known
    guess = Camera(1.3 * cam.f_px, (cam.pp[0] + 20, cam.pp[1] - 15), cam.q_cam_table, cam.t_cam_table)
    inp = segment_problem_inputs(segs, sigma_px=0.1)
    pr = reconstruct_projective(inp, guess, max_iterations=60)
    up = upgrade_right_angles(pr, CUBE_GROUPS, CUBE_RIGHT_ANGLES)
    assert up.status == "ok", up.message
    ends = np.asarray(truth["points"])[np.asarray(truth["segments"])]
    al = align_to_lines(up.points[inp.endpoint_index()], ends[inp.segment_ids])
    # zero noise: the structure is the cube's up to a similarity (measured 1.5e-8, side 100) and
    # the intrinsics come back (measured 1e-10 relative), up to the projective solve's tolerance
    assert al.rms_lines < 1e-4
    f = up.K[:, 0, 0] * guess.f_px
    pp = up.K[:, :2, 2] * guess.f_px + np.asarray(guess.pp)
    assert np.max(np.abs(f / cam.f_px - 1)) < 1e-6 and np.max(np.abs(pp - cam.pp)) < 1e-3
    # rotations orthonormal, and K [R | t] is the upgraded camera P G (up to scale), to rounding
    assert np.max(np.abs(np.einsum("jab,jcb->jac", up.R_cam_obj, up.R_cam_obj) - np.eye(3))) < 1e-9
    KRt = up.K @ np.concatenate([up.R_cam_obj, up.t_cam_obj[:, :, None]], axis=2)
    PG = pr.cameras() @ up.G
    unit = lambda A: A / np.linalg.norm(A, axis=(1, 2))[:, None, None] * np.sign(A[:, 2, 3])[:, None, None]
    assert np.max(np.abs(unit(KRt) - unit(PG))) < 1e-9
    # right angles alone fix only 3 of the absolute conic's 5 degrees of freedom on a cube
    alone = upgrade_right_angles(pr, CUBE_GROUPS, CUBE_RIGHT_ANGLES, square_pixels=False)
    assert alone.status == "degenerate" and "5 needed" in alone.message
    with pytest.raises(ValueError, match="at least 3 parallel groups"):
        upgrade_right_angles(pr, CUBE_GROUPS[:2], CUBE_RIGHT_ANGLES)
    with pytest.raises(ValueError, match="not in the reconstruction"):
        upgrade_right_angles(pr, CUBE_GROUPS + [[40, 41]], CUBE_RIGHT_ANGLES)
