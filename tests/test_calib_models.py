"""Calibration with COLMAP's camera models (OpenCV's projection): a seeded synthetic calibration
against the truth, the unobservable flag of a flat grid turning on a table, the missing-term
warning, cross-validation, and BoofCV's real chessboard against OpenCV's calibrateCamera."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.calibrate import CalibrationOptions, GridObservations, calibrate
from calib.target import DotGrid
from reconstruct.geometry.model import look_at
from reconstruct.geometry.rotations import rz

CHESS = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "boofcv_sony_dsc_hx5v" \
    / "Sony_DSC-HX5V_Chess"
K_TRUE = np.array([[520.0, 0, 330.0], [0, 510.0, 236.0], [0, 0, 1]])
DIST_TRUE = np.array([-0.25, 0.08, 0.001, -0.0015, 0.0])
NOISE_PX = 0.1


def synthetic(motion, K=K_TRUE, dist=DIST_TRUE, n_frames=12, seed=0):
    """Exact ``cv2.projectPoints`` of a flat 7x9 grid (30 mm pitch) plus Gaussian noise: turning
    on a table seen from 45 degrees above, or held by hand (tilts up to ~30 degrees)."""
    rng = np.random.default_rng(seed)
    target = DotGrid(7, 9, 30.0, 15.0)
    R_ct, t_ct = look_at([0.0, -400.0, 350.0])
    uv = []
    for j in range(n_frames):
        if motion == "turntable":
            R, t = R_ct @ rz(np.radians(4.0 * j)), t_ct
        else:
            R = cv2.Rodrigues(np.array([np.pi, 0, 0]))[0] @ cv2.Rodrigues(rng.uniform(-0.5, 0.5, 3))[0]
            t = np.array([*rng.uniform(-30, 30, 2), rng.uniform(450, 600)])
        x, _ = cv2.projectPoints(target.points_in_obj(), cv2.Rodrigues(R)[0], t, K, dist)
        uv.append(x.reshape(-1, 2) + NOISE_PX * rng.normal(size=(target.n_dots, 2)))
    return GridObservations(target, (640, 480), np.array(uv), ["found"] * n_frames)


def test_opencv_model_against_the_truth():
    res = calibrate(synthetic("free"), CalibrationOptions(motion="free", camera_model="opencv",
                                                          correct_bias=False))
    js = res.to_json()
    assert js["model"] == "OPENCV" and js["unobservable"] == [] and not js["warnings"]
    truth = [520.0, 510.0, 330.0, 236.0, -0.25, 0.08, 0.001, -0.0015]
    z = (np.array(js["params"]) - truth) / np.array(res.sigma["params"])
    assert np.all(np.abs(z) < 4), z  # 8 parameters within 4 of their sigma (seeded)
    # the residual sd matches the injected noise: sigma_hat is per coordinate; 10 % for
    # 1512 residuals less 80 parameters (the sd of an sd estimate is ~2 %)
    assert res.engine.sigma_hat == pytest.approx(NOISE_PX, rel=0.1)
    assert js["K"][0][0] == js["fx"] and js["dist"] == pytest.approx(js["params"][4:] + [0.0])
    cv = js["cross_validation"]
    assert cv["consistent"] and set(cv["params"]) == {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"}


def test_flat_grid_on_a_turntable_flags_what_it_cannot_fix():
    # square pixels, principal point at the image centre: what is held is held at the truth
    K = np.array([[520.0, 0, 330.0], [0, 520.0, 239.5], [0, 0, 1]])
    res = calibrate(synthetic("turntable", K=K, n_frames=24),
                    CalibrationOptions(motion="turntable", camera_model="OPENCV", correct_bias=False))
    js = res.to_json()
    # the views share one vanishing line: cy and the aspect fy/fx are free (a 2-dim null space)
    assert sorted(js["unobservable"]) == ["cy", "fy"]
    assert js["fy"] == js["fx"] and js["cy"] == 239.5 and res.sigma["cy"] == 0
    for name, truth in (("fx", 520.0), ("cx", 330.0)):
        assert abs(js[name] - truth) < 4 * res.sigma[name], name  # 4 sigma (seeded)


def test_missing_terms_named_not_rejected():
    # the truth has fx != fy and distortion; a square-pixel pinhole model must say what it lacks
    res = calibrate(synthetic("free"), CalibrationOptions(motion="free", camera_model="SIMPLE_PINHOLE",
                                                          correct_bias=False))
    terms = {e["term"] for e in res.model_error if e["significant"]}
    assert "radial distortion" in terms
    assert any("radial distortion" in w for w in res.warnings)
    res = calibrate(synthetic("free", dist=np.zeros(5)),
                    CalibrationOptions(motion="free", camera_model="SIMPLE_PINHOLE", correct_bias=False))
    assert [e["term"] for e in res.model_error if e["significant"]] == ["fx != fy"]


def test_fix_and_model_options_checked():
    with pytest.raises(ValueError, match="not a parameter of OPENCV"):
        CalibrationOptions(camera_model="opencv", fix=("k3",)).check()
    with pytest.raises(ValueError, match="give camera_model"):
        CalibrationOptions(fix=("cx",)).check()
    with pytest.raises(ValueError, match="camera model must be one of"):
        CalibrationOptions(camera_model="fisheye").check()
    res = calibrate(synthetic("free"), CalibrationOptions(motion="free", camera_model="OPENCV",
                                                          fix=("p1", "p2"), correct_bias=False,
                                                          cross_validate=False))
    assert res.to_json()["params"][6:] == [0.0, 0.0] and res.sigma["params"][6] == 0


def test_cli_refuses_model_with_projection(tmp_path, capsys):
    from calib.cli import main
    assert main([str(tmp_path), "--grid", "7x7", "--pitch", "19mm", "--out", str(tmp_path / "c.json"),
                 "--model", "opencv", "--projection", "scaled"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--model" in err[0]


def test_boofcv_chessboard_against_opencv():
    if not CHESS.is_dir():
        pytest.skip(f"BoofCV chessboard photos not found at {CHESS}")
    rows, cols = 6, 4  # inner corners of BoofCV's 7x5-square board
    target = DotGrid(rows, cols, 30.0, 15.0)
    uv = []
    for path in sorted(CHESS.glob("frame*.jpg")):
        ok, corners = cv2.findChessboardCornersSB(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), (cols, rows))
        assert ok, path.name
        uv.append(corners.reshape(-1, 2).astype(float))
    obs = GridObservations(target, (640, 480), np.array(uv), ["found"] * len(uv))
    res = calibrate(obs, CalibrationOptions(motion="free", camera_model="OPENCV", correct_bias=False))
    js = res.to_json()
    obj = [target.points_in_obj().astype(np.float32)] * len(uv)
    _, K, *_ = cv2.calibrateCamera(obj, [u.astype(np.float32) for u in uv], (640, 480), None, None,
                                   flags=cv2.CALIB_FIX_K3)
    ours = np.array([js["fx"], js["fy"], js["cx"], js["cy"]])
    # the bound: within 2 px of OpenCV's fit of the same model on the same corners (ours
    # rejects ~10 of 312 corners at 3 sigma, OpenCV none: measured differences 0.9-1.8 px)
    np.testing.assert_allclose(ours, [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], atol=2.0)
    cv = js["cross_validation"]
    # sigma consistent with the halves' difference: the chi-square test passes (measured ratio
    # 1.6, p 0.008 against the 0.001 threshold) and the focal lengths are within 3 predicted sigma
    assert cv["consistent"] and abs(cv["params"]["fx"]["z"]) < 3 and abs(cv["params"]["fy"]["z"]) < 3
