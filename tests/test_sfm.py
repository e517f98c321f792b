"""Structure and motion from tracks (reconstruct.scan.sfm) against the simulator's ground truth."""

import numpy as np
import pytest

from helpers_bench import robustness
from reconstruct.geometry.align import align_similarity
from reconstruct.geometry.rig import Camera
from reconstruct.geometry.status import NO_PARALLAX
from reconstruct.scan.depth import camera_in_front, reflect_in_depth
from reconstruct.scan.options import SfmOptions
from reconstruct.scan.sfm import reconstruct
from reconstruct.features.tracks import Tracks
from turntable_sim.presets import simulate



def sim_case(preset="szeliski93-sphere", **overrides):
    sim = simulate("object", preset, tracks_only=True, **overrides)
    t = sim.tracks
    tracks = Tracks(t[:, 0].astype(np.int64), t[:, 1].astype(np.int64), t[:, 2:4])
    T = sim.truth
    K = np.array(T["K"])
    camera = Camera(K[0, 0], (K[0, 2], K[1, 2]), tuple(T["q_cam_table"]), tuple(T["t"]),
                    image_size=tuple(T["image_size"]), source="truth")
    return tracks, camera, T, np.array(T["points"]), sim


def err3d(res, truth_points):
    return align_similarity(res.points_xyz, truth_points[res.track_ids]).rms


def sigma_hat_px(res):
    """Residual standard deviation per coordinate, corrected for the estimated parameters."""
    m = res.model
    n_active = int(m.point_active.sum() + m.frame_active.sum() + m.global_active.sum())
    r = res.residuals_px()[~res.rejected]
    return float(np.sqrt(np.sum(r ** 2) / (r.size - n_active)))


@pytest.mark.parametrize("mode", ["turntable", "free"])
def test_zero_noise_structure_and_motion_come_back_exactly(mode):
    tracks, camera, T, P, _ = sim_case(seed=0, noise=0.0)
    res = reconstruct(tracks, camera, SfmOptions(mode=mode, reject_sigma=None), truth_points=P)
    assert res.usable, res.message
    # 1e-5 of a sphere of diameter 100: rounding of the 6-decimal track file plus LM tolerances
    assert err3d(res, P) < 1e-3
    assert res.rms_px < 1e-5   # tracks.csv precision (1e-6 px) and the stopping tolerances
    # frame 0 is the gauge: angles relative to it equal the true steps (1e-4 deg from 1e-6 px data)
    np.testing.assert_allclose(res.angles_deg() - res.angles_deg()[0], T["angles_deg"], atol=1e-4)
    # the per-iteration 3D error against the truth is recorded and ends at the exact structure
    assert res.history[0]["err3d_similarity"] > 10 and res.history[-1]["err3d_similarity"] < 1e-3


def test_free_motion_1deg_start_heading_for_depth_reversal_is_corrected():
    # seed 0 at 1°: from the flat start LM crawls towards the depth-reversed solution (err3d ~40
    # after 100 iterations); the depth probe's reflection converges to the exact structure
    tracks, camera, _, P, _ = sim_case(seed=0, noise=0.0, step_deg=1.0)
    res = reconstruct(tracks, camera, SfmOptions(mode="free", reject_sigma=None), truth_points=P)
    assert res.usable and res.depth_reversals == 1
    assert err3d(res, P) < 1e-3


@pytest.mark.parametrize("mode,step", [("turntable", 4), ("free", 4)])
def test_error_over_seeded_draws_sits_at_the_cramer_rao_bound(mode, step):
    errors, sigmas, bounds = [], [], []
    for seed in range(4):
        tracks, camera, T, P, _ = sim_case(seed=seed, noise=0.5, step_deg=step)
        res = reconstruct(tracks, camera, SfmOptions(mode=mode, reject_sigma=None), truth_points=P)
        assert res.usable, res.message
        errors.append(err3d(res, P))
        sigmas.append(sigma_hat_px(res))
        bounds.append(robustness.predicted_rms(res, T, 0.5))   # Fisher information at the truth
    rms_error, crb = np.sqrt(np.mean(np.square(errors))), np.sqrt(np.mean(np.square(bounds)))
    # 4 draws of an RMS over 96 points: the RMS of 4 squared errors scatters by ~+-35 %; an
    # efficient estimator sits at the bound, so allow 0.6-1.5x
    assert 0.6 * crb < rms_error < 1.5 * crb, (errors, crb)
    # residual std per coordinate equals the injected 0.5 px (3 % = sampling error of ~1200 dof x4)
    np.testing.assert_allclose(np.mean(sigmas), 0.5, rtol=0.03)


def test_incremental_full_turn_of_partial_tracks():
    # 72 frames of 5 deg: tracks end where points turn away; the batch start would be far off
    tracks, camera, T, P, _ = sim_case("textured-sphere", seed=3, noise=0.2, frames=72)
    res = reconstruct(tracks, camera, SfmOptions(mode="turntable"), truth_points=P)
    assert res.usable, res.message
    assert len(res.stages) > 5 and res.stages[0]["n_frames"] == 5
    # 1 % of the object size (diameter 100) is the target; at 0.2 px noise it is ~0.07
    assert err3d(res, P) < 1.0
    steps = np.diff(res.angles_deg())
    # 0.1 deg: 0.2 px noise over ~100 tracks per frame gives steps good to a few 0.01 deg
    np.testing.assert_allclose(steps, 5.0, atol=0.1)


def test_refined_camera_from_a_rough_guess():
    tracks, camera, T, P, _ = sim_case("textured-sphere", seed=3, noise=0.3, frames=36)
    guess = Camera.guess(T["image_size"], tilt_deg=125.0, fov_deg=20.0)   # true: 135 deg, f 2000
    res = reconstruct(tracks, guess, SfmOptions(mode="turntable", refine_camera=True), truth_points=P)
    assert res.usable, res.message
    j = res.to_json()
    assert j["f_px"] > 0 and all(res.model.in_front(res.params))
    # f and tilt: 2 % and 2 deg, an order above their spread at 0.3 px noise over 36 frames
    assert abs(j["f_px"] / 2000.0 - 1) < 0.02 and abs(j["tilt_deg"] - 135.0) < 2.0
    assert err3d(res, P) < 1.0     # 1 % of the diameter
    # 0.25 deg: the worst frame (few points left at 0.3 px) was measured 0.13 deg off
    np.testing.assert_allclose(res.angles_deg(), T["angles_deg"], atol=0.25)
    # the scale, the shift along the axis and the object origin are gauges here: distance,
    # t_cam_table and c have no standard deviation (null, with the reason); f and tilt, which no
    # gauge move changes, have one
    sig = j["sigma"]
    assert sig["distance"] is None and sig["t_cam_table"] is None and sig["c"] is None
    assert set(sig["gauge"]) == {"distance", "t_cam_table", "c"} and "scale" in sig["gauge"]["distance"]
    assert sig["f_px"] > 0 and sig["tilt_deg"] > 0
    # why: with another point holding the gauge, the delta method gives f and tilt the same sigma
    # but the distance another (measured 12.1 with the solve's point, 14.9 with point 10, on 1085)
    from reconstruct.scan.sigmas import covariance_solve, fitted_noise
    from reconstruct.geometry.uncertainty import derived_sigmas
    m, p = res.model, res.params
    noise = fitted_noise(m, p, res.rejected)
    by_gauge = []
    for k in (np.flatnonzero(~m.point_active.all(axis=1))[0], 10):
        m.point_active = np.ones_like(m.point_active)
        m.point_active[k] = False
        by_gauge.append(derived_sigmas(m, p, covariance_solve(m, p, "schur"), noise))
    a, b = by_gauge
    # 1e-6: one first-order quantity computed through two covariances (measured 1.5e-14 apart)
    assert a["f_px"] == pytest.approx(b["f_px"], rel=1e-6)
    assert a["tilt_deg"] == pytest.approx(b["tilt_deg"], rel=1e-6)
    assert abs(a["distance"] / b["distance"] - 1) > 0.1


def test_outliers_are_rejected_and_dropouts_tolerated():
    tracks, camera, T, P, sim = sim_case(seed=2, noise=0.3, step_deg=4.0, outliers=0.02, dropout=0.1)
    res = reconstruct(tracks, camera, SfmOptions(mode="turntable"), truth_points=P)
    assert res.usable
    outlier_rows = np.flatnonzero(sim.outlier)
    rejected_rows = res.obs_index[res.rejected]
    # every gross outlier (10-50 px) is rejected; few inliers go with them (3-sigma: ~1 % of them)
    assert set(outlier_rows) <= set(rejected_rows)
    assert len(rejected_rows) < len(outlier_rows) + 0.03 * len(tracks)
    assert err3d(res, P) < 2 * robustness.sphere_bound("turntable", 4.0, 0.5)


def _negative_twin(model, params):
    """The mirror twin by hand: ``x -> diag(1, 1, -1) x`` in the camera frame with ``f`` (P1) or
    ``eta`` (P2) negated, built from table-frame reflections."""
    from reconstruct.geometry.rotations import quat_from_matrix
    S, S_y = np.diag([1.0, 1.0, -1.0]), np.diag([1.0, -1.0, 1.0])
    out = params.copy()
    out.points[...] = params.points @ S_y
    _, q_sl = model.block("q_cam_table")
    out.globals_[q_sl] = quat_from_matrix(S @ model.R_cam_table(params) @ S_y)
    out.frames[:, 0] = -params.frames[:, 0]
    names = ("f", "t") if model.projection == "p1" else ("eta",)
    for name in names:
        _, sl = model.block(name)
        out.globals_[sl] = -params.globals_[sl] if name != "t" else S @ params.globals_[sl]
    return out


@pytest.mark.parametrize("projection", ["p1", "p2"])
def test_camera_in_front_is_the_exact_mirror_twin(projection):
    tracks, camera, *_ = sim_case(seed=1, noise=0.0, step_deg=2.0)
    res = reconstruct(tracks, camera, SfmOptions(mode="turntable", reject_sigma=None,
                                                 projection=projection))
    m, p = res.model, res.params
    assert camera_in_front(m, p) is p                       # f > 0 already: unchanged
    twin = _negative_twin(m, p)
    assert m.f_px(twin) < 0
    np.testing.assert_allclose(m.project(twin), m.project(p), atol=1e-8)   # exact ambiguity
    back = camera_in_front(m, twin)
    assert m.f_px(back) > 0 and np.all(m.in_front(back))
    # reflecting twice is the identity (1e-9: rounding of quaternion <-> matrix conversions)
    np.testing.assert_allclose(back.points, p.points, atol=1e-9)
    np.testing.assert_allclose(back.frames, p.frames, atol=1e-12)
    np.testing.assert_allclose(np.abs(back.globals_), np.abs(p.globals_), atol=1e-9)


def test_reflect_in_depth_keeps_images_under_weak_perspective():
    # a far camera (f 90000 at distance 100000: orthographic to 1e-3) makes the reversal exact
    tracks, camera, _, P, _ = sim_case(seed=1, noise=0.0, step_deg=2.0, f_px=90000.0, distance=100000.0)
    res = reconstruct(tracks, camera, SfmOptions(mode="free", reject_sigma=None, depth_check=False))
    flipped = reflect_in_depth(res.model, res.params)
    moved = np.abs(res.model.project(flipped) - res.model.project(res.params)).max()
    # perspective effects of depth +-50 at distance 1e5 on a 90 px image: ~0.05 px
    assert moved < 0.1
    # but the shape is mirrored: under near-orthography exactly one of the two is the true shape
    errors = sorted(align_similarity(x.points, P[res.track_ids]).rms for x in (res.params, flipped))
    assert errors[0] < 1 and errors[1] > 10


def test_bad_input_raises_and_degenerate_input_says_why():
    tracks, camera, *_ = sim_case(seed=0, frames=8)
    with pytest.raises(ValueError, match="no tracks"):
        reconstruct(Tracks.empty(), camera)
    two = np.isin(tracks.frame, [0, 1])
    with pytest.raises(ValueError, match="at least three frames"):
        reconstruct(Tracks(tracks.frame[two], tracks.track[two], tracks.uv[two]), camera)
    with pytest.raises(ValueError, match="mode"):
        reconstruct(tracks, camera, SfmOptions(mode="sideways"))
    with pytest.raises(ValueError, match="f_px"):
        Camera(-1.0, (0, 0), (1, 0, 0, 0), (0, 0, 10))
    first = tracks.frame == 0
    n0 = int(first.sum())
    still = Tracks(np.repeat(np.arange(5), n0), np.tile(tracks.track[first], 5),
                   np.tile(tracks.uv[first], (5, 1)))          # five identical frames
    res = reconstruct(still, camera)
    assert res.status == NO_PARALLAX and not res.usable and "parallax" in res.message


def test_scan_json_has_angles_for_every_frame_id_and_points_by_track():
    tracks, camera, T, P, _ = sim_case(seed=0, noise=0.2, step_deg=4.0)
    keep = tracks.frame != 3                                     # a frame id with no observations
    gap = Tracks(tracks.frame[keep], tracks.track[keep], tracks.uv[keep])
    res = reconstruct(gap, camera, SfmOptions(mode="turntable"), truth_points=P)
    j = res.to_json()
    assert len(j["angles_deg"]) == 8 and j["angles_deg"][3] is None
    # 0.3 deg: angles of a 90 px sphere at 0.2 px noise scatter by ~0.05-0.1 deg
    np.testing.assert_allclose([a for a in j["angles_deg"] if a is not None],
                               [a for k, a in enumerate(T["angles_deg"]) if k != 3], atol=0.3)
    assert [p["track"] for p in j["points"]] == sorted(set(gap.track.tolist()))
    assert set(j) >= {"rms_px", "iterations", "history", "points", "rejected", "q_cam_table",
                      "f_px", "err3d"}
    # sigma: per frame id like the angles, 0 at the gauge frame, 0 for the known camera's globals
    sig = j["sigma"]
    assert len(sig["angles_deg"]) == 8 and sig["angles_deg"][3] is None and sig["angles_deg"][0] == 0.0
    assert all(s > 0 for s in sig["angles_deg"][1:] if s is not None)
    assert sig["f_px"] == sig["tilt_deg"] == sig["distance"] == 0.0 and sig["gauge"] == {}
    obs = res.observations()
    assert obs["uv_observed"].shape == obs["uv_predicted"].shape == (res.model.n_observations, 2)


def test_angle_sigmas_predict_the_angle_errors_over_noise_draws():
    # turntable, camera known, 8 frames of 4 deg at 0.5 px; frame 0 is the gauge in both the
    # reconstruction and the comparison (angles relative to frame 0)
    errors, sigmas = [], []
    for seed in range(30):
        tracks, camera, T, _, _ = sim_case(seed=seed, noise=0.5, step_deg=4.0)
        res = reconstruct(tracks, camera, SfmOptions(mode="turntable", reject_sigma=None))
        assert res.usable, res.message
        angles = res.angles_deg() - res.angles_deg()[0]
        errors.append((angles - np.subtract(T["angles_deg"], T["angles_deg"][0]))[1:])
        sigmas.append(res.sigma["angles_deg"][1:])
    ratio = np.sqrt(np.mean(np.square(errors))) / np.sqrt(np.mean(np.square(sigmas)))
    # the RMS of n Gaussian draws scatters by 1/sqrt(2 n) relative; n = 30 (the frames of one draw
    # share its points, so they are not counted as independent): 13 %, three of which is 39 %
    # (measured 0.98)
    assert 0.61 < ratio < 1.39, ratio


def test_free_motion_rotation_errors_follow_the_covariance_over_noise_draws():
    # free motion, camera known, 8 frames of 4 deg at 0.5 px. The error of frame j's rotation in the
    # engine's tangent coordinates (R_hat = Exp(2 e_j) R_true; frame 0 is the gauge, held at the
    # truth) against the covariance of the solve at the fitted noise: e^T C^-1 e over the 21
    # rotation components is chi-square with 21 dof per draw when the solve is efficient and the
    # covariance honest. Whitening uses every mode, where the RMS angle error of 30 draws hangs on
    # one weak mode (one dof per draw: seeds 0-29 gave 1.36x by chance, 200 more draws 0.99x)
    from reconstruct.geometry.rotations import quat_from_matrix, quat_to_matrix, rz
    from reconstruct.scan.result import _rotvecs
    from reconstruct.scan.sigmas import covariance_solve, fitted_noise
    d2 = []
    for seed in range(12):
        tracks, camera, T, _, _ = sim_case(seed=seed, noise=0.5, step_deg=4.0)
        res = reconstruct(tracks, camera, SfmOptions(mode="free", reject_sigma=None))
        assert res.usable, res.message
        m, p = res.model, res.params
        cov = covariance_solve(m, p, "schur")
        rows = {tuple(e): i for i, e in enumerate(cov.covariance.index)}
        pick = [rows[("frame", "q_j", j, a)] for j in range(1, m.n_frames) for a in range(3)]
        C = cov.covariance.matrix[np.ix_(pick, pick)] * fitted_noise(m, p, res.rejected) ** 2
        R_true = rz(np.radians(np.asarray(T["angles_deg"], float)[res.frame_ids]))
        R_err = quat_to_matrix(m.value(p, "q_j")) @ np.transpose(R_true, (0, 2, 1))
        e = (_rotvecs(quat_from_matrix(R_err)) / 2)[1:].ravel()
        d2.append(e @ np.linalg.solve(C, e))
    # 12 draws x 21 dof: the mean of chi-square/dof has sd sqrt(2 / 252) = 0.089; 3 sd either side
    # (measured 1.16 on these seeds, 0.93 on seeds 60-71, 0.97 over seeds 60-119)
    assert 0.73 < np.mean(d2) / 21 < 1.27, np.mean(d2) / 21


def test_free_motion_angle_gradient_is_the_central_difference():
    from reconstruct.geometry.rotations import quat_from_rotvec, quat_plus
    from reconstruct.scan.result import _rotvecs, mean_axis
    from reconstruct.geometry.uncertainty import angle_about_axis_gradient_deg
    q = quat_from_rotvec(np.random.default_rng(1).normal(size=(5, 3)))
    axis = mean_axis(_rotvecs(q))
    h = 1e-6  # central differences: error ~h^2 times the third derivative, far below 1e-6 deg
    numeric = np.stack([(np.degrees(_rotvecs(quat_plus(q, h * e)) @ axis)
                         - np.degrees(_rotvecs(quat_plus(q, -h * e)) @ axis)) / (2 * h) for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(angle_about_axis_gradient_deg(_rotvecs(q), axis), numeric, atol=1e-6)


def test_free_motion_with_the_focal_length_estimated():
    # the uncalibrated free-motion mode: f (P1) estimated with the poses; from 15 % off
    tracks, camera, _, P, _ = sim_case(seed=1, noise=0.3, step_deg=8.0, frames=12)
    start = Camera(camera.f_px * 1.15, camera.pp, camera.q_cam_table, camera.t_cam_table,
                   image_size=camera.image_size)
    res = reconstruct(tracks, start, SfmOptions(mode="free", refine_camera=True), truth_points=P)
    assert res.usable and res.model.projection == "p1"
    # 3 %: f is weakly determined by 88 deg of perspective views of a 90 px sphere (measured 1.5 %)
    assert abs(res.model.f_px(res.params) / camera.f_px - 1) < 0.03
    assert err3d(res, P) < 1.0


def test_per_observation_whitening_equals_sigma_and_is_checked():
    tracks, camera, _, P, _ = sim_case(seed=2, noise=0.5, step_deg=4.0)
    by_sigma = reconstruct(tracks, camera, SfmOptions(mode="turntable", sigma_px=0.5))
    W = np.broadcast_to(np.eye(2) / 0.5, (len(tracks), 2, 2))
    by_info = reconstruct(tracks, camera, SfmOptions(mode="turntable"), sqrt_info=W)
    # the same whitened problem: the same iterates to rounding
    np.testing.assert_allclose(by_info.points_xyz, by_sigma.points_xyz, atol=1e-9)
    assert by_info.iterations == by_sigma.iterations
    with pytest.raises(ValueError, match="sqrt_info"):
        reconstruct(tracks, camera, sqrt_info=W[:-1])


@pytest.mark.parametrize("mode", ["turntable", "free"])
def test_start_from_a_factorisation_reaches_the_flat_start_solution(mode):
    from reconstruct.scan.initialise import initial_params, problem_inputs
    from reconstruct.scan.inputs import build_model
    tracks, camera, _, P, _ = sim_case(seed=1, noise=0.5, step_deg=4.0)
    options = SfmOptions(mode=mode, reject_sigma=None)
    model = build_model(problem_inputs(tracks), "turntable" if mode == "turntable" else "rigid", "p2")
    init = initial_params("tomasi-kanade", tracks, camera, model)
    assert init.usable, init.message
    flat = reconstruct(tracks, camera, options, truth_points=P)
    started = reconstruct(tracks, camera, options, truth_points=P, start=init.params)
    assert started.usable, started.message
    # one batch from the start: one stage, no depth probe
    assert len(started.stages) == 1 and started.depth_reversals == 0
    # the same minimum: the structures agree to 1 % of the 0.5 px noise's 3D error (~1.9, the CRB);
    # LM stops at |cost change| / cost 1e-6, which leaves ~0.007 along free motion's weak
    # depth-scale valley (turntable: ~1e-4)
    assert align_similarity(started.points_xyz, flat.points_xyz).rms < 1e-2 * err3d(flat, P)
    # the same cost up to that stopping tolerance (1e-6 relative on the cost, ~1e-6 on its root)
    assert started.rms_px == pytest.approx(flat.rms_px, rel=1e-5)


def test_start_with_the_wrong_layout_is_refused():
    tracks, camera, _, _, _ = sim_case(seed=0, noise=0.0)
    base = reconstruct(tracks, camera, SfmOptions(reject_sigma=None))
    bad = base.params.copy()
    bad.points = bad.points[:-1]
    with pytest.raises(ValueError, match="start.points"):
        reconstruct(tracks, camera, SfmOptions(reject_sigma=None), start=bad)
    with pytest.raises(ValueError, match="start must be"):
        reconstruct(tracks, camera, start="flat")


@pytest.mark.parametrize("step", [30.0, -20.0])
def test_pair_steps_recover_the_true_angles(step):
    from reconstruct.scan.stages import compact
    from reconstruct.scan.starts import pair_step_angles
    tracks, camera, T, _, _ = sim_case(seed=2, noise=0.0, step_deg=step, frames=8)
    theta = pair_step_angles(compact(tracks, 1.0), camera)
    # zero noise: the grid search refines to 0.01 deg, so the chained angles are off by at most
    # 0.005 deg a step (7 steps), plus rounding of the 6-decimal tracks
    np.testing.assert_allclose(np.degrees(theta), np.subtract(T["angles_deg"], T["angles_deg"][0]),
                               atol=0.04)


def test_epipolar_cost_is_zero_at_the_true_step_only():
    from reconstruct.geometry.rotations import quat_to_matrix
    from reconstruct.scan.stages import compact
    from reconstruct.scan.starts import epipolar_cost
    tracks, camera, _, _, _ = sim_case(seed=3, noise=0.0, step_deg=10.0, frames=2)
    d = compact(tracks, 1.0)
    both = np.intersect1d(d.ipoint[d.iframe == 0], d.ipoint[d.iframe == 1])
    K = np.array([[camera.f_px, 0, camera.pp[0]], [0, camera.f_px, camera.pp[1]], [0, 0, 1.0]])
    x = lambda j: (d.uv[(d.iframe == j) & np.isin(d.ipoint, both)] - K[:2, 2]) / camera.f_px
    steps = np.radians([-10.0, 5.0, 10.0, 20.0])
    cost = epipolar_cost(x(0), x(1), quat_to_matrix(np.array(camera.q_cam_table)),
                         np.array(camera.t_cam_table), steps, camera.f_px)
    # exact tracks (1e-6 px) give a Sampson cost at rounding level at the true step; 5 degrees off
    # moves the epipolar lines by pixels, so every other candidate costs far more
    assert cost[2] < 1e-6 and np.all(np.delete(cost, 2) > 1.0), cost
    with pytest.raises(ValueError, match="x_a and x_b"):
        epipolar_cost(x(0), x(0)[:-1], np.eye(3), np.ones(3), steps, 1.0)


def test_angle_start_auto_keeps_the_paper_start_at_small_steps():
    tracks, camera, _, P, _ = sim_case(seed=0, noise=0.5, step_deg=2.0)
    res = reconstruct(tracks, camera, SfmOptions(reject_sigma=None), truth_points=P)
    assert res.usable and res.angle_start == "flat"
    with pytest.raises(ValueError, match="angle_start"):
        SfmOptions(angle_start="zero").check()


def test_free_motion_over_seven_degrees_is_ambiguous_in_depth_and_says_so():
    # 8 frames of 1 deg at 0.5 px, free motion: the depth-reversed structure fits within chi-square
    # ~1-5 (seed 1 keeps it: 3D error 41 on a sphere of diameter 100); either way not usable
    for seed in (0, 1):
        tracks, camera, _, P, _ = sim_case(seed=seed, noise=0.5, step_deg=1.0)
        res = reconstruct(tracks, camera, SfmOptions(mode="free", sigma_px=0.5), truth_points=P)
        assert res.status == "ambiguous" and not res.usable, res.message
        assert "depth-reversed structure" in res.message
        assert res.model is not None and res.to_json()["usable"] is False   # kept for inspection
        # the stages' depth verdicts go into scan.json as strict JSON (no NaN or inf)
        import json
        assert "chi2_gap" in json.loads(json.dumps(res.to_json(), allow_nan=False))["stages"][0]["reflection"]


def test_usability_names_the_first_reason():
    from reconstruct.scan.verdict import usability
    decided = {"chi2_gap": 50.0, "gap_rel": 0.9, "behind_discarded": 0}
    undecided = {"chi2_gap": 2.0, "gap_rel": 0.9, "behind_discarded": 0}
    stage = lambda v, superseded=False: {"n_frames": 8, "reflection": v, "superseded": superseded}
    assert usability([stage(decided)], 0, 1.0, 50.0) == ("ok", "")
    assert usability([stage(decided)], 3, 1.0, 50.0)[0] == "behind_camera"
    assert usability([stage(undecided)], 0, 1.0, 50.0)[0] == "ambiguous"
    # a first window solved again with more frames no longer counts; nor does the same structure
    # (gap 1 %) or a discarded branch behind the camera
    assert usability([stage(undecided, True), stage(decided)], 0, 1.0, 50.0)[0] == "ok"
    assert usability([stage(dict(undecided, gap_rel=0.01))], 0, 1.0, 50.0)[0] == "ok"
    assert usability([stage(dict(undecided, behind_discarded=4))], 0, 1.0, 50.0)[0] == "ok"
    assert usability([stage(None)], 0, 30.0, 50.0)[0] == "uncertain"
    assert usability([stage(None)], 0, float("inf"), 50.0)[0] == "uncertain"
    assert usability([stage(None)], 0, float("nan"), 50.0)[0] == "ok"     # not computed


def test_cauchy_loss_absorbs_track_outliers_without_rejection():
    tracks, camera, _, P, _ = sim_case(seed=0, noise=0.5, step_deg=4.0)
    clean = reconstruct(tracks, camera, SfmOptions(sigma_px=0.5, reject_sigma=None), truth_points=P)
    tracks, camera, _, P, _ = sim_case(seed=0, noise=0.5, step_deg=4.0, outliers=0.1)
    plain = reconstruct(tracks, camera, SfmOptions(sigma_px=0.5, reject_sigma=None), truth_points=P)
    robust = reconstruct(tracks, camera, SfmOptions(sigma_px=0.5, reject_sigma=None, loss="cauchy"),
                         truth_points=P)
    assert robust.usable, robust.message
    # measured 1.15x the clean error (1.76) with 10 % outliers of 10-50 px; plain least squares 16x.
    # 1.4x leaves room for the seed, 5x is far below what the outliers do unweighted
    assert err3d(robust, P) < 1.4 * err3d(clean, P), (err3d(robust, P), err3d(clean, P))
    assert err3d(plain, P) > 5 * err3d(clean, P)
    for bad in (dict(loss="l1"), dict(loss="huber", loss_scale=0.0), dict(loss_scale=float("nan"))):
        with pytest.raises(ValueError, match="loss"):
            SfmOptions(**bad).check()


@pytest.mark.parametrize("mode", ["turntable", "free"])
def test_three_sigma_pass_rejects_nothing_of_exact_tracks(mode):
    # zero noise, stated sigma 1 px: the residuals are rounding (1e-6 px); without the engine's floor
    # on the noise estimate (1e-2 of the stated sigma) 61 (turntable) and 44 (free) of ~760 exact
    # observations were rejected
    tracks, camera, _, P, _ = sim_case(seed=0, noise=0.0, step_deg=4.0)
    res = reconstruct(tracks, camera, SfmOptions(mode=mode, reject_sigma=3.0), truth_points=P)
    assert res.usable and res.rejected.sum() == 0
    assert err3d(res, P) < 1e-3   # as without rejection: rounding and LM tolerances
