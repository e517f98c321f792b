"""TurntableModel: agreement with cv2.projectPoints, conversions, whitening, validation."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import reconstruct.geometry.model as model_module
from reconstruct.geometry.model import (TurntableModel, look_at, recommended_masks, sqrt_info_line_endpoint,
                               sqrt_info_point)
from reconstruct.geometry.problem import Params
from reconstruct.geometry.rotations import quat_from_matrix, quat_from_rotvec, quat_multiply

# Two closed forms of the same pixel (hundreds of px) agree to a few ulps; 1e-9 px leaves margin
# for the longer chain (rotations, distortion) and is far below any convention error (>= 1e-3 px).
PIXEL_TOL = 1e-9


def scene(motion="turntable", projection="p1", n_points=30, n_frames=6, distortion=True, seed=1,
          sigma_px=None):
    rng = np.random.default_rng(seed)
    ipoint, iframe = (a.ravel() for a in np.meshgrid(np.arange(n_points), np.arange(n_frames),
                                                     indexing="ij"))
    model = TurntableModel(ipoint, iframe, np.zeros((ipoint.size, 2)), motion=motion,
                           projection=projection, sigma_px=sigma_px)
    R_cam_table, t_cam_table = look_at([0.0, -400.0, 300.0], [0.0, 0.0, 20.0])
    values = dict(xyz=rng.uniform(-60, 60, size=(n_points, 3)), q_cam_table=quat_from_matrix(R_cam_table),
                  c=[5.0, -3.0, 10.0], pp=[639.5, 479.5], k=[-0.12, 0.03] if distortion else [0.0, 0.0])
    f_px = 1400.0
    if projection == "p1":
        values.update(t=t_cam_table, f=f_px)
    else:
        values.update(t_xy=t_cam_table[:2], s=f_px / t_cam_table[2], eta=1.0 / t_cam_table[2])
    theta = np.radians(np.arange(n_frames) * 15.0)
    if motion == "turntable":
        values["theta"] = theta
    elif motion == "rigid":
        values["q_j"] = quat_multiply(quat_from_rotvec(0.05 * rng.normal(size=(n_frames, 3))),
                                      quat_from_rotvec(np.outer(theta, [0.0, 0.0, 1.0])))
        values["t_j"] = 5.0 * rng.normal(size=(n_frames, 3))
    params = model.initial_params(**values)
    return model, params


@pytest.mark.parametrize("distortion", [False, True])
@pytest.mark.parametrize("motion,projection", [("turntable", "p1"), ("turntable", "p2"),
                                               ("rigid", "p1"), ("rigid", "p2")])
def test_project_matches_cv2_project_points(motion, projection, distortion):
    model, params = scene(motion, projection, distortion=distortion)
    uv = model.project(params)
    R, t = model.cam_from_object(params)
    for j in range(model.n_frames):
        sel = model.iframe == j
        expected, _ = cv2.projectPoints(params.points[model.ipoint[sel]], cv2.Rodrigues(R[j])[0], t[j],
                                        model.K(params), model.dist_coeffs(params))
        np.testing.assert_allclose(uv[sel], expected[:, 0], atol=PIXEL_TOL)


def test_turntable_pose_written_independently_matches_cv2():
    # the simulator's formulation: K [R | t] with R = R_cam_table Rz(theta), t = t_cam_table -
    # R c, built here with scipy, not with the model's helpers
    model, params = scene("turntable", "p1", distortion=True)
    q = params.globals_[0:4]
    R_ct = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()
    c = model.value(params, "c")
    K = np.array([[1400.0, 0, 639.5], [0, 1400.0, 479.5], [0, 0, 1]])
    uv = model.project(params)
    for j, theta in enumerate(model.value(params, "theta")):
        R = R_ct @ Rotation.from_euler("z", theta).as_matrix()
        t = model.value(params, "t") - R @ c
        sel = model.iframe == j
        expected, _ = cv2.projectPoints(params.points[model.ipoint[sel]], cv2.Rodrigues(R)[0], t, K,
                                        np.array([-0.12, 0.03, 0.0, 0.0]))
        np.testing.assert_allclose(uv[sel], expected[:, 0], atol=PIXEL_TOL)


def test_p1_p2_conversion_keeps_pixels_and_round_trips():
    model, params = scene("turntable", "p1")
    model.global_active[model.block("t")[1].start + 2] = False
    p2_model, p2_params = model.to_projection(params, "p2")
    assert p2_model.projection == "p2"
    np.testing.assert_allclose(p2_model.project(p2_params), model.project(params), atol=PIXEL_TOL)
    assert p2_model.f_px(p2_params) == pytest.approx(model.f_px(params), rel=1e-14)
    np.testing.assert_allclose(p2_model.t_cam_table(p2_params), model.t_cam_table(params), rtol=1e-14)
    assert not p2_model.global_active[p2_model.block("eta")[1]].any()  # t_z inactive -> eta inactive
    back_model, back_params = p2_model.to_projection(p2_params, "p1")
    np.testing.assert_allclose(back_params.globals_, params.globals_, rtol=1e-13)
    np.testing.assert_array_equal(back_model.global_active, model.global_active)


def test_conversion_refuses_orthographic_and_zero_depth():
    model, params = scene("turntable", "p2")
    with pytest.raises(ValueError, match="eta = 0"):
        model.to_projection(model.with_value(params, "eta", 0.0), "p1")
    model1, params1 = scene("turntable", "p1")
    with pytest.raises(ValueError, match="t_z = 0"):
        model1.to_projection(model1.with_value(params1, "t", [0.0, 0.0, 0.0]), "p2")


def test_reporting_conversions():
    model, params = scene("turntable", "p2")
    # camera 400 back and 280 above the look-at point: looking down atan(280/400)
    expected_tilt = 90.0 + np.degrees(np.arctan2(280.0, 400.0))
    assert model.tilt_deg(params) == pytest.approx(expected_tilt, abs=1e-9)
    assert model.distance(params) == pytest.approx(np.linalg.norm(look_at([0, -400.0, 300.0],
                                                                          [0, 0, 20.0])[1]))
    assert model.f_px(params) == pytest.approx(1400.0)
    np.testing.assert_allclose(model.K(params), [[1400.0, 0, 639.5], [0, 1400.0, 479.5], [0, 0, 1]])
    np.testing.assert_allclose(model.R_cam_table(params) @ model.R_cam_table(params).T, np.eye(3),
                               atol=1e-15)


def test_residuals_are_whitened_and_match_the_injected_noise():
    sigma = 0.7
    model, params = scene("turntable", "p2", n_points=200, n_frames=10, sigma_px=sigma, seed=5)
    rng = np.random.default_rng(11)
    model.uv = model.project(params) + sigma * rng.normal(size=(model.n_observations, 2))
    r = model.evaluate(params, jacobians=False).residuals
    np.testing.assert_allclose(r, (model.project(params) - model.uv) / sigma, atol=1e-12)
    # 4000 unit-variance samples: the sample std has standard error 1/sqrt(2 * 4000) = 0.011; 4 of
    # them keeps this seeded check far from flaky while still catching a wrong sigma (>= 5 % off)
    assert np.std(r) == pytest.approx(1.0, abs=0.045)


def test_general_whitening_applies_w_to_residual_and_jacobians():
    model, params = scene("turntable", "p1", n_points=5, n_frames=2)
    rng = np.random.default_rng(2)
    W = np.eye(2) + 0.4 * rng.normal(size=(model.n_observations, 2, 2))
    whitened = TurntableModel(model.ipoint, model.iframe, model.uv, sqrt_info=W)
    plain, ev = model.evaluate(params), whitened.evaluate(params)
    np.testing.assert_allclose(ev.residuals, np.einsum("nij,nj->ni", W, plain.residuals), atol=1e-9)
    for a, b in ((ev.J_point, plain.J_point), (ev.J_frame, plain.J_frame), (ev.J_global, plain.J_global)):
        np.testing.assert_allclose(a, np.einsum("nij,njk->nik", W, b), atol=1e-9)


def test_sqrt_info_helpers():
    W = sqrt_info_point([0.5, 2.0])
    np.testing.assert_allclose(W[0], 2.0 * np.eye(2))
    np.testing.assert_allclose(W[1], 0.5 * np.eye(2))
    d = np.array([[3.0, 4.0], [1.0, 0.0]])
    c_perp, c_par = 4.0, 0.004 * 4.0
    W = sqrt_info_line_endpoint(d, c_perp, c_par)
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    normal = np.stack([-unit[:, 1], unit[:, 0]], axis=1)
    C = c_perp * normal[:, :, None] * normal[:, None, :] + c_par * unit[:, :, None] * unit[:, None, :]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", W, W), C, atol=1e-14)  # W^T W = C (eq. 14)
    # an error along the line costs sqrt(c_par) per pixel, across it sqrt(c_perp)
    np.testing.assert_allclose(np.linalg.norm(np.einsum("nij,nj->ni", W, unit), axis=1), np.sqrt(c_par))
    np.testing.assert_allclose(np.linalg.norm(np.einsum("nij,nj->ni", W, normal), axis=1), np.sqrt(c_perp))
    with pytest.raises(ValueError, match="zero-length"):
        sqrt_info_line_endpoint([[0.0, 0.0]], 1.0, 0.0)
    with pytest.raises(ValueError, match="positive"):
        sqrt_info_point(0.0, 3)


def test_chunked_evaluation_equals_one_pass(monkeypatch):
    model, params = scene("rigid", "p2", n_points=7, n_frames=3)
    one_pass = model.evaluate(params)
    monkeypatch.setattr(model_module, "_CHUNK", 4)
    chunked = model.evaluate(params)
    for name in ("residuals", "J_point", "J_frame", "J_global"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(one_pass, name))


def test_subset_evaluates_the_chosen_observations_alike():
    model, params = scene("rigid", "p2", n_points=7, n_frames=3, sigma_px=np.linspace(0.5, 2, 21))
    index = np.array([20, 3, 11])
    sub = model.subset(index)
    assert (sub.n_points, sub.n_frames, sub.n_observations) == (7, 3, 3)
    whole, part = model.evaluate(params), sub.evaluate(params)
    for name in ("residuals", "J_point", "J_frame", "J_global"):
        # the same arithmetic on the same rows: identical to the last bit
        np.testing.assert_array_equal(getattr(part, name), getattr(whole, name)[index])


def test_named_values_round_trip():
    model, params = scene("rigid", "p1", n_points=4, n_frames=3)
    assert model.value(params, "f") == 1400.0
    assert model.value(params, "t_j").shape == (3, 3)
    new = model.with_value(params, "t_j", np.ones((3, 3)))
    np.testing.assert_array_equal(model.value(new, "t_j"), 1.0)
    np.testing.assert_array_equal(model.value(params, "xyz"), params.points)  # original untouched
    named = model.named(params)  # the contract's named(): block names do not collide
    assert named["t"].shape == (3,) and named["t_j"].shape == (3, 3)
    with pytest.raises(ValueError, match="unknown block 'theta'"):
        model.value(params, "theta")
    with pytest.raises(ValueError, match=r"block 'pp' must have shape \(2,\)"):
        model.with_value(params, "pp", [1.0, 2.0, 3.0])


def test_default_masks_and_eq_7_defaults():
    model, params = scene("turntable", "p2")
    assert not model.global_active[model.block("k")[1]].any()
    assert model.global_active[model.block("s")[1]].all()
    projective = TurntableModel([0, 1, 2, 3], [0, 0, 1, 1], np.zeros((4, 2)), motion="projective")
    assert not projective.global_active.any()
    p = projective.initial_params(xyz=np.zeros((4, 3)))
    assert projective.value(p, "s") == 1.0 and projective.value(p, "eta") == 1.0
    np.testing.assert_array_equal(projective.value(p, "M_j"), np.tile(np.eye(3).ravel(), (2, 1)))


def test_in_front():
    model, params = scene("turntable", "p1", n_points=3, n_frames=2)
    assert model.in_front(params).all()
    behind = model.with_value(params, "t", -model.value(params, "t"))
    assert not model.in_front(behind).any()


def test_in_front_p2_follows_the_sign_of_the_depth():
    # P2 depth is 1/eta + z: a negative eta puts the table origin behind the camera, so points
    # near it (1 + eta z > 0) are behind, not in front; eta = 0 is orthographic.
    model, params = scene("turntable", "p2", n_points=3, n_frames=2)
    assert model.in_front(params).all()
    eta = float(model.value(params, "eta"))
    assert not model.in_front(model.with_value(params, "eta", -eta)).any()
    assert model.in_front(model.with_value(params, "eta", 0.0)).all()


@pytest.mark.parametrize("kwargs,match", [
    (dict(uv=np.zeros((3, 3))), r"uv must have shape \(N, 2\)"),
    (dict(uv=np.array([[0.0, np.nan]] * 3)), "uv must be finite"),
    (dict(ipoint=[0, 1]), r"ipoint must have shape \(N,\)"),
    (dict(iframe=[0.0, 0.5, 1.0]), "iframe must hold integers"),
    (dict(ipoint=[0, -1, 1]), r"ipoint must lie in \[0, "),
    (dict(n_frames=1, iframe=[0, 1, 1]), r"iframe must lie in \[0, 1\)"),
    (dict(motion="spin"), "motion must be one of"),
    (dict(projection="p3"), "projection must be one of"),
    (dict(motion="projective", projection="p1"), "uses projection 'p2'"),
    (dict(sigma_px=1.0, sqrt_info=np.zeros((3, 2, 2))), "either sigma_px or sqrt_info"),
    (dict(sqrt_info=np.zeros((3, 2))), r"sqrt_info must be a finite \(N, 2, 2\)"),
    (dict(sigma_px=-1.0), "sigma_px must be a positive"),
    (dict(uv=np.zeros((0, 2)), ipoint=[], iframe=[]), "no observations"),
])
def test_bad_input_raises_value_error_naming_the_expectation(kwargs, match):
    args = dict(ipoint=[0, 1, 2], iframe=[0, 0, 1], uv=np.zeros((3, 2)))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        TurntableModel(args.pop("ipoint"), args.pop("iframe"), args.pop("uv"), **args)


def test_bad_params_raise():
    model, params = scene("turntable", "p1", n_points=3, n_frames=2)
    with pytest.raises(ValueError, match=r"params.frames must have shape \(2, 1\)"):
        model.evaluate(Params(params.points, np.zeros((3, 1)), params.globals_))
    bad = params.copy()
    bad.points[0, 0] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        model.project(bad)


def test_recommended_masks_bad_requests():
    model, params = scene("rigid", "p1", n_points=4, n_frames=3)
    with pytest.raises(ValueError, match="scenario must be one of"):
        recommended_masks(model, "selfcal")
    with pytest.raises(ValueError, match="needs params"):
        recommended_masks(model, "sfm")
    one_frame, p1 = scene("turntable", "p1", n_points=4, n_frames=1)
    with pytest.raises(ValueError, match="at least 2 frames"):
        recommended_masks(one_frame, "sfm", p1)
