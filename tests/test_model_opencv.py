"""TurntableModel with OpenCV's projection and COLMAP's camera models: equal to cv2.projectPoints,
the whole-problem Jacobian by central differences for every camera model, conversions with P1/P2
exact, and the gauge of a calibration counted from the rank."""

import cv2
import numpy as np
import pytest

from reconstruct.geometry import cameras
from reconstruct.geometry.model import TurntableModel, dense_jacobian, look_at, plus_active, recommended_masks
from reconstruct.geometry.rotations import quat_from_matrix, quat_from_rotvec, quat_multiply

# every coefficient non-zero, so no derivative hides behind a zero factor
FULL = np.array([600.0, 590.0, 320.0, 240.0, -0.2, 0.05, 0.003, -0.002, 0.01, 0.02, -0.01, 0.003])


def make_scene(motion, camera_model, n_points=5, n_frames=3, seed=0):
    rng = np.random.default_rng(seed)
    ipoint, iframe = (a.ravel() for a in np.meshgrid(np.arange(n_points), np.arange(n_frames), indexing="ij"))
    n = ipoint.size
    model = TurntableModel(ipoint, iframe, np.zeros((n, 2)), motion=motion, projection="opencv",
                           camera_model=camera_model,
                           sqrt_info=np.eye(2) * 2.0 + 0.3 * rng.normal(size=(n, 2, 2)))
    R_ct, t_ct = look_at([0.0, -3.5, 3.5])
    intrinsics = cameras.params_from_full(camera_model, cameras.full_from_params(
        camera_model, [FULL[cameras.FULL.index({"f": "fx", "k": "k1"}.get(name, name))]
                       for name in cameras.CAMERA_MODELS[camera_model]]))
    values = dict(xyz=rng.uniform(-1, 1, size=(n_points, 3)), q_cam_table=quat_from_matrix(R_ct),
                  c=[0.1, -0.2, 0.3], t=t_ct)
    values.update(zip(cameras.CAMERA_MODELS[camera_model], intrinsics))
    theta = np.radians(25.0 * np.arange(n_frames)) + 0.1
    if motion == "turntable":
        values["theta"] = theta
    else:
        values["q_j"] = quat_multiply(quat_from_rotvec(0.05 * rng.normal(size=(n_frames, 3))),
                                      quat_from_rotvec(np.outer(theta, [0.0, 0.0, 1.0])))
        values["t_j"] = 0.2 * rng.normal(size=(n_frames, 3))
    params = model.initial_params(**values)
    model.uv = model.project(params) + rng.normal(size=(n, 2))
    return model, params


@pytest.mark.parametrize("camera_model", list(cameras.CAMERA_MODELS))
@pytest.mark.parametrize("motion", ["turntable", "rigid"])
def test_whole_jacobian_central_differences(motion, camera_model):
    model, params = make_scene(motion, camera_model)
    model.point_active[:] = True
    model.frame_active[:] = True
    model.global_active[:] = True
    J = dense_jacobian(model, params)
    h = 1e-6
    numeric = np.stack([(model.evaluate(plus_active(model, params, h * e), False).residuals
                         - model.evaluate(plus_active(model, params, -h * e), False).residuals).ravel()
                        / (2 * h) for e in np.eye(J.shape[1])], axis=1)
    # as tests/test_model_gradients.py: rounding ~eps|r|/h, truncation ~h^2; 1e-6 of the largest
    np.testing.assert_allclose(J, numeric, atol=1e-6 * np.abs(numeric).max())


def test_projection_equals_cv2_projectPoints():
    model, params = make_scene("rigid", "FULL_OPENCV")
    R, t = model.cam_from_object(params)
    for j in range(model.n_frames):
        sel = model.iframe == j
        uv, _ = cv2.projectPoints(params.points[model.ipoint[sel]], cv2.Rodrigues(R[j])[0], t[j],
                                  model.K(params), model.dist_coeffs(params))
        np.testing.assert_allclose(model.project(params)[sel], uv[:, 0], atol=1e-9)  # float64 rounding


@pytest.mark.parametrize("source", ["p1", "p2"])
def test_conversions_with_p1_and_p2_are_exact(source):
    ipoint, iframe = np.repeat(np.arange(4), 3), np.tile(np.arange(3), 4)
    p1 = TurntableModel(ipoint, iframe, np.zeros((12, 2)), projection="p1")
    R_ct, t_ct = look_at([0.0, -3.0, 3.0])
    params = p1.initial_params(np.random.default_rng(1).uniform(-1, 1, (4, 3)), theta=[0.0, 0.3, 0.6],
                               q_cam_table=quat_from_matrix(R_ct), t=t_ct, f=700.0, pp=[300.0, 200.0],
                               k=[-0.1, 0.02])
    p1.global_active[-2:] = True                  # k estimated: the activity must follow
    model, p = p1.to_projection(params, source)
    general, pg = model.to_projection(p, "opencv", "RADIAL")
    np.testing.assert_allclose(general.project(pg), p1.project(params), atol=1e-9)
    assert general.value(pg, "f") == pytest.approx(700.0) and general.global_active[-2:].all()
    back, pb = general.to_projection(pg, source)
    np.testing.assert_allclose(back.project(pb), p1.project(params), atol=1e-9)
    opencv, po = general.to_projection(pg, "opencv", "OPENCV")
    assert not opencv.global_active[opencv.block("p1")[1]].any()  # P1 has no tangential terms
    with pytest.raises(ValueError, match="fx != fy"):
        opencv.to_projection(opencv.with_value(po, "fy", 710.0), "p1")


def test_calibration_gauge_of_a_general_camera():
    # free motion: q_cam_table, c, t absorbed by the frame poses (9); with them fixed, a non-flat
    # target fixes every OPENCV parameter (full rank)
    model, params = make_scene("rigid", "OPENCV", n_points=12, n_frames=4)
    pa, fa, ga = recommended_masks(model, "calibration", params)
    model.point_active[:], model.frame_active[:], model.global_active[:] = pa, fa, ga
    J = dense_jacobian(model, params)
    sv = np.linalg.svd(J, compute_uv=False)
    assert J.shape[1] == 4 * 6 + 8 and sv[-1] > 1e-8 * sv[0]  # gauge directions are ~1e-16
