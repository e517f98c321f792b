"""turntable-scan with a camera P1/P2 cannot hold: calib.json with fx != fy and tangential terms,
an OpenCV FileStorage YAML, the scan on OpenCV's projection, and the exports carrying the model."""

import json

import cv2
import numpy as np
import pytest

from reconstruct.features.tracks import Tracks
from reconstruct.geometry.rotations import rz
from reconstruct.output.export import colmap_text, nerfstudio_transforms
from reconstruct.geometry.rig import Camera
from reconstruct.scan.options import SfmOptions
from reconstruct.scan.sfm import reconstruct
from turntable_sim.presets import simulate

K_GEN = np.array([[905.0, 0, 321.0], [0, 890.0, 238.0], [0, 0, 1]])
DIST_GEN = np.array([0.02, 0.0, 1e-3, -5e-4, 0.0])


def calib_json(K=K_GEN, dist=DIST_GEN, **extra):
    return dict({"K": np.asarray(K).tolist(), "dist": np.asarray(dist).tolist(),
                 "q_cam_table": [1.0, 0, 0, 0], "t": [0.0, 0.0, 100.0], "image_size": [640, 480]}, **extra)


def test_calib_json_with_fx_ne_fy_and_tangential_is_kept():
    cam = Camera.from_calib_json(calib_json(model="OPENCV"))
    assert cam.camera_model == "OPENCV" and cam.intrinsics[:4] == (905.0, 890.0, 321.0, 238.0)
    np.testing.assert_array_equal(cam.dist(), DIST_GEN)
    # square pixels and k1, k2 only: the P1/P2 camera as before (no general intrinsics)
    assert Camera.from_calib_json(calib_json(np.diag([900.0, 900.0, 1.0]), [0.01, 0, 0, 0, 0])).intrinsics is None
    with pytest.raises(ValueError, match="skew"):
        Camera.from_calib_json(calib_json([[905.0, 0.3, 321.0], [0, 890.0, 238.0], [0, 0, 1]]))
    with pytest.raises(ValueError, match="cannot hold fx != fy"):
        Camera.from_calib_json(calib_json(model="RADIAL"))


def test_opencv_filestorage_yaml(tmp_path):
    path = tmp_path / "camera.yaml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K_GEN)
    fs.write("distortion_coefficients", DIST_GEN.reshape(1, -1))
    fs.release()
    cam = Camera.from_opencv_yaml(path)
    assert cam.source == "opencv-yaml" and cam.image_size == (640, 480)
    np.testing.assert_array_equal(cam.K(), K_GEN)
    (tmp_path / "bad.yaml").write_text("%YAML:1.0\n---\nimage_width: 640\n")
    with pytest.raises(ValueError, match="camera_matrix"):
        Camera.from_opencv_yaml(tmp_path / "bad.yaml")


@pytest.fixture(scope="module")
def general_scan():
    """The paper's sphere (8 frames 4 degrees apart) seen by a camera with fx != fy and tangential
    distortion: exact cv2.projectPoints, reconstructed with that camera known."""
    T = simulate("object", "szeliski93-sphere", tracks_only=True, noise=0.0, step_deg=4.0, seed=4).truth
    P, R_ct, t = np.array(T["points"]), np.array(T["R_cam_table"]), np.array(T["t"])
    frame, track, uv = [], [], []
    for j, angle in enumerate(T["angles_deg"]):
        R = R_ct @ rz(np.radians(angle))
        x, _ = cv2.projectPoints(P, cv2.Rodrigues(R)[0], t, K_GEN, DIST_GEN)
        frame += [j] * len(P)
        track += list(range(len(P)))
        uv.append(x.reshape(-1, 2))
    cam = Camera.from_calib_json(calib_json(q_cam_table=T["q_cam_table"], t=T["t"]))
    res = reconstruct(Tracks(np.array(frame), np.array(track), np.vstack(uv)), cam,
                      SfmOptions(mode="turntable", reject_sigma=None))
    return res, P


def test_scan_with_a_general_camera(general_scan):
    res, P = general_scan
    assert res.usable and res.model.projection == "opencv"
    # exact observations: residuals at rounding, the structure back (the same camera model)
    assert res.rms_px < 1e-4
    js = res.to_json()
    assert js["K"][0][0] == pytest.approx(905.0) and js["K"][1][1] == pytest.approx(890.0)


def test_exports_carry_the_model(general_scan):
    res, _ = general_scan
    line = colmap_text(res)["cameras.txt"].splitlines()[-1].split()
    assert line[1] == "OPENCV"
    # COLMAP's corner origin: cx, cy + 0.5
    np.testing.assert_allclose([float(v) for v in line[4:]], [905.0, 890.0, 321.5, 238.5, *DIST_GEN[:4]])
    ns = nerfstudio_transforms(res)
    assert (ns["fl_x"], ns["fl_y"], ns["p1"], ns["p2"]) == pytest.approx((905.0, 890.0, 1e-3, -5e-4))
    json.dumps(ns)


def test_cli_scans_with_a_general_calibration(tmp_path, general_scan):
    from reconstruct.scan.cli import main
    res, _ = general_scan
    t = res.tracks
    rows = "\n".join(f"{f},{k},{u:.17g},{v:.17g}" for f, k, (u, v) in zip(t.frame, t.track, t.uv))
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "tracks.csv").write_text("frame,track,u,v\n" + rows + "\n")
    T = simulate("object", "szeliski93-sphere", tracks_only=True, noise=0.0, step_deg=4.0, seed=4).truth
    (tmp_path / "calib.json").write_text(json.dumps(calib_json(q_cam_table=T["q_cam_table"], t=T["t"])))
    assert main([str(tmp_path / "in" / "tracks.csv"), "--out", str(tmp_path / "scan"), "--calibration",
                 str(tmp_path / "calib.json"), "--quiet"]) == 0
    scan = json.loads((tmp_path / "scan" / "scan.json").read_text())
    assert scan["model"] == "OPENCV" and scan["dist"] == pytest.approx(DIST_GEN[:5].tolist())
    assert (tmp_path / "scan" / "cameras.txt").read_text().splitlines()[-1].split()[1] == "OPENCV"
