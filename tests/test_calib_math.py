"""calib.calibrate: initialisation pieces against exact synthetic values, the tilt derivative and the
delta-method standard deviations against central differences through a dense covariance."""

import numpy as np
import pytest

from calib.calibrate import (CalibrationOptions, GridObservations, calibrate, derived_sigmas,
                             focal_from_homographies, pose_from_homography, turntable_from_poses)
from calib.target import DotGrid
from reconstruct.geometry.model import dense_jacobian, plus_active
from reconstruct.geometry.rotations import (quat_from_matrix, quat_from_rotvec, quat_plus, quat_to_matrix, rz,
                                   tilt_deg_gradient, tilt_deg_of_quat)
from turntable_sim.presets import simulate
from turntable_sim.rig import make_rig, rot_x

TARGET = DotGrid(7, 7, 19.0, 9.5)


def _homography(K, R, t):
    return K @ np.column_stack([R[:, 0], R[:, 1], t])


def test_focal_and_pose_from_exact_homographies():
    K = np.array([[800.0, 0, 320.5], [0, 800.0, 240.25], [0, 0, 1]])
    rng = np.random.default_rng(1)
    Hs, poses = [], []
    for _ in range(3):
        R = rot_x(np.radians(140.0)) @ rz(rng.uniform(0, 2 * np.pi))
        t = np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), 400.0])
        Hs.append(3.7 * _homography(K, R, t))  # any scale
        poses.append((R, t))
    f = focal_from_homographies(Hs, (320.5, 240.25))
    assert f == pytest.approx(800.0, rel=1e-9)  # exact data: only rounding
    for H, (R, t) in zip(Hs, poses):
        R_est, t_est = pose_from_homography(-H, K)  # the sign of H must not matter
        np.testing.assert_allclose(R_est, R, atol=1e-9)
        np.testing.assert_allclose(t_est, t, atol=1e-7)


def test_turntable_principal_point_is_refused():
    with pytest.raises(ValueError, match="principal point is not observable"):
        CalibrationOptions(motion="turntable", estimate_pp=True).check()


def test_focal_from_fronto_parallel_view_is_none():
    K = np.diag([800.0, 800.0, 1.0])
    H = _homography(K, np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 500.0]))
    assert focal_from_homographies([H], (0.0, 0.0)) is None


def test_turntable_from_exact_poses():
    rig = make_rig(900.0, tilt_deg=120.0, distance=700.0, angles_deg=[0.0, 7.0, 15.0, 100.0, 190.0, 280.0, 370.0],
                   c=(3.0, -4.0, 0.0))
    poses = [rig.pose_cam_obj(j) for j in range(rig.n_frames)]
    theta, R_ct, c, t = turntable_from_poses(np.array([p[0] for p in poses]),
                                             np.array([p[1] for p in poses]))
    np.testing.assert_allclose(np.degrees(theta), rig.angles_deg, atol=1e-9)
    np.testing.assert_allclose(R_ct, rig.R_cam_table, atol=1e-12)
    np.testing.assert_allclose(c, rig.c, atol=1e-9)
    np.testing.assert_allclose(t, rig.t_cam_table, atol=1e-9)


@pytest.mark.parametrize("rotvec", [(2.0, 0.1, -0.2), (0.3, -0.2, 0.1), (-2.9, 0.5, 0.3), (1.5, 0.2, 1.1)])
def test_tilt_gradient_central_difference(rotvec):
    q = quat_from_rotvec(np.array(rotvec))
    h = 1e-6  # central differences: error ~h^2 * third derivative, far below the 1e-6 tolerance
    numeric = [(tilt_deg_of_quat(quat_plus(q, h * e)) - tilt_deg_of_quat(quat_plus(q, -h * e))) / (2 * h)
               for e in np.eye(3)]
    np.testing.assert_allclose(tilt_deg_gradient(q), numeric, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("rotvec", [(2.0, 0.1, -0.2), (1.5, 0.2, 1.1)])
def test_tilt_is_the_angle_between_the_axes_and_ignores_the_table_gauge(rotvec):
    q = quat_from_rotvec(np.array(rotvec))
    R = quat_to_matrix(q)
    # 1e-9 degrees: two closed forms of one angle, rounding only
    assert tilt_deg_of_quat(q) == pytest.approx(np.degrees(np.arccos(R[2, 2])), abs=1e-9)
    for phi in (0.3, 2.0, -1.2):   # the turntable gauge: R Rz(phi) with angles shifted by -phi
        assert tilt_deg_of_quat(quat_from_matrix(R @ rz(phi))) == pytest.approx(tilt_deg_of_quat(q), abs=1e-9)


def _noisy_observations(seed, frames=6, noise_px=0.1, **rig):
    sim = simulate("grid", "szeliski93-calib", frames=frames, tracks_only=True, step_deg=15.0, **rig)
    uv = np.array(sim.truth["centroids_px"], float)
    uv += np.random.default_rng(seed).normal(0.0, noise_px, uv.shape)
    return GridObservations(TARGET, sim.truth["image_size"], uv, ["found"] * frames), sim.truth


@pytest.mark.parametrize("projection,motion", [("scaled", "turntable"), ("pinhole", "turntable"),
                                               ("scaled", "free"), ("pinhole", "free")])
def test_derived_sigmas_match_dense_delta_method(projection, motion):
    obs, _ = _noisy_observations(0, f_px=450.0, distance=300.0, tilt_deg=135.0)
    res = calibrate(obs, CalibrationOptions(projection=projection, motion=motion,
                                            estimate_pp=motion == "free", reject_sigma=None))
    m, p = res.model, res.params
    J = dense_jacobian(m, p)
    C = np.linalg.inv(J.T @ J) * res.engine.sigma_hat ** 2
    if motion == "turntable":
        funcs = {"f_px": m.f_px, "tilt_deg": m.tilt_deg, "distance": m.distance}
    else:  # frame 0's pose stands for the camera
        def frame0(params):
            R, t = m.cam_from_object(params)
            return R[0], t[0]
        funcs = {"f_px": m.f_px, "tilt_deg": lambda q: tilt_deg_of_quat(quat_from_matrix(frame0(q)[0])),
                 "distance": lambda q: np.linalg.norm(frame0(q)[1])}
    if motion == "free":
        funcs["cx"] = lambda q: m.K(q)[0, 2]
    sig = derived_sigmas(m, p, res.engine)
    h = 1e-6  # tangent step; the quantities are smooth, central differences good to ~1e-10 relative
    for name, fn in funcs.items():
        grad = np.array([(fn(plus_active(m, p, h * e)) - fn(plus_active(m, p, -h * e))) / (2 * h)
                         for e in np.eye(J.shape[1])])
        expected = np.sqrt(grad @ C @ grad)
        # 1e-4: the finite-difference gradient is good to ~1e-7 relative; the covariance itself is the
        # same matrix computed two ways (engine Schur blocks vs dense inverse)
        assert sig[name] == pytest.approx(expected, rel=1e-4), name


def test_schur_and_ceres_give_the_same_calibration():
    obs, _ = _noisy_observations(1, f_px=450.0, distance=300.0, tilt_deg=135.0)
    out = [calibrate(obs, CalibrationOptions(solver=solver)) for solver in ("schur", "ceres")]
    a, b = (r.to_json() for r in out)
    # both follow Ceres' LM schedule to the same optimum; the function tolerance (1e-6 of the cost)
    # leaves differences far below the standard deviations
    assert a["f_px"] == pytest.approx(b["f_px"], abs=1e-3 * a["sigma"]["f_px"])
    for key in ("f_px", "tilt_deg", "distance"):
        assert a["sigma"][key] == pytest.approx(b["sigma"][key], rel=1e-6), key
