"""The calibrate-camera command on small rendered sequences: a calibration against the truth, the
OpenCV YAML read back by cv2.FileStorage, and the bad-input table (one line, exit status, nothing
written)."""

import json
import shutil

import cv2
import numpy as np
import pytest

from calib.cli import main
from turntable_sim.presets import simulate

#: a small wide-angle rig: 320x240, the grid ~150 px across, dots ~12 px
RIG = dict(f_px=240.0, image_size=(320, 240), distance=300.0, tilt_deg=135.0, step_deg=10.0,
           image_noise=0.5)
GRID = ["--grid", "7x7", "--pitch", "19mm"]


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """Four rendered frames and their truth in a folder."""
    d = tmp_path_factory.mktemp("seq")
    sim = simulate("grid", "szeliski93-calib", frames=4, **RIG)
    for j, im in enumerate(sim.images):
        cv2.imwrite(str(d / f"frame_{j:03d}.png"), im)
    (d / "truth.json").write_text(json.dumps(sim.truth))
    return d, sim.truth


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    return code, err


def test_calibrates_rendered_frames(sequence, tmp_path, capsys):
    d, truth = sequence
    out, yaml, report = tmp_path / "calib.json", tmp_path / "camera.yaml", tmp_path / "report"
    code, err = _run(capsys, d, *GRID, "--out", out, "--opencv-yaml", yaml, "--min-frames", 4,
                     "--report", report, "--truth", d / "truth.json")
    assert code == 0, err
    assert err.count("\n") == 1 and "RMS" in err and "rejected" in err and str(out) in err
    calib = json.loads(out.read_text())
    for key in ("projection", "K", "f_px", "s", "eta", "cx", "cy", "dist", "image_size", "R_cam_table",
                "t", "c", "tilt_deg", "distance", "angles_deg", "rms_px", "sigma", "frames_used",
                "iterations", "history"):
        assert key in calib, key
    # 4 frames of 49 dots detected to ~0.03 px: the covariance predicts f to ~0.1 %; the detector's
    # systematic error of up to 0.1 px at the grid's border rows (see docs/calibrate-camera.md) is the
    # larger term, and the bounds (0.5 %, 0.1 deg, 0.5 %, 0.05 deg RMS) hold with room
    assert calib["f_px"] == pytest.approx(truth["K"][0][0], rel=5e-3)
    assert calib["tilt_deg"] == pytest.approx(truth["tilt_deg"], abs=0.1)
    assert calib["distance"] == pytest.approx(truth["distance"], rel=5e-3)
    angles = np.array(calib["angles_deg"], float)
    assert np.sqrt(np.mean((angles - truth["angles_deg"]) ** 2)) < 0.05
    assert calib["rms_px"] < 0.1  # detection noise of a 0.5-grey-level image is a few 0.01 px
    fs = cv2.FileStorage(str(yaml), cv2.FILE_STORAGE_READ)
    np.testing.assert_allclose(fs.getNode("camera_matrix").mat(), calib["K"], rtol=1e-12)
    assert fs.getNode("distortion_coefficients").mat().shape == (1, 5)
    assert int(fs.getNode("image_width").real()) == 320 and int(fs.getNode("image_height").real()) == 240
    assert fs.getNode("avg_reprojection_error").real() == pytest.approx(calib["rms_px"])
    fs.release()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calib.json", "camera.yaml", "report"]
    assert (report / "report.html").is_file()
    assert json.loads((report / "report.json").read_text())["kind"] == "calibration"


def _broken(tmp_path, sequence, kind):
    d, _ = sequence
    bad = tmp_path / "images"
    if kind == "missing":
        return bad
    bad.mkdir()
    if kind == "empty dir":
        (bad / "notes.txt").write_text("no images here")
    elif kind == "empty file":
        shutil.copy(d / "frame_000.png", bad / "a.png")
        (bad / "b.png").write_bytes(b"")
    elif kind == "unreadable":
        shutil.copy(d / "frame_000.png", bad / "a.png")
        (bad / "b.png").write_bytes(b"this is not a png")
    elif kind == "sizes differ":
        shutil.copy(d / "frame_000.png", bad / "a.png")
        cv2.imwrite(str(bad / "b.png"), np.full((100, 100), 200, np.uint8))
    elif kind == "no grid":
        for j in range(3):
            cv2.imwrite(str(bad / f"{j}.png"), np.full((240, 320), 200, np.uint8))
    return bad


@pytest.mark.parametrize("kind,extra,message", [
    ("missing", [], "is not a directory"),
    ("empty dir", [], "no images"),
    ("empty file", [], "is empty"),
    ("unreadable", [], "cannot be read"),
    ("sizes differ", [], "one size"),
    ("no grid", [], "grid was found in 0 of 3"),
    (None, ["--grid", "7by7"], "ROWSxCOLS"),
    (None, ["--pitch", "19furlong"], "unit"),
    (None, ["--min-frames", "5"], "grid was found in 4 of 4"),
    (None, ["--motion", "turntable", "--estimate-pp"], "not observable"),
])
def test_bad_input(sequence, tmp_path, capsys, kind, extra, message):
    images = sequence[0] if kind is None else _broken(tmp_path, sequence, kind)
    out = tmp_path / "out" / "calib.json"
    out.parent.mkdir()
    argv = [images, *GRID, "--out", out, "--opencv-yaml", out.parent / "c.yaml", *extra]
    code, err = _run(capsys, *argv)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("calibrate-camera: error:") and message in err, err
    assert list(out.parent.iterdir()) == []  # nothing written, not even a temporary file


def test_refuses_to_overwrite_an_input(sequence, capsys):
    d, _ = sequence
    before = (d / "frame_000.png").read_bytes()
    code, err = _run(capsys, d, *GRID, "--out", d / "frame_000.png")
    assert code == 2 and "input" in err
    assert (d / "frame_000.png").read_bytes() == before


def test_a_foreign_frame_is_rejected_and_the_robust_loss_runs(sequence, tmp_path, capsys):
    """Frame 2 replaced by one of another sequence (tilt 120 deg): with --motion turntable (the
    default) it is skipped with its reason in calib.json; --loss cauchy reaches the solver and the
    other frames calibrate as before."""
    d, truth = sequence
    images = tmp_path / "images"
    shutil.copytree(d, images, ignore=shutil.ignore_patterns("*.json"))
    other = simulate("grid", "szeliski93-calib", frames=4, **dict(RIG, tilt_deg=120.0, step_deg=25.0))
    cv2.imwrite(str(images / "frame_002.png"), other.images[2])
    out = tmp_path / "calib.json"
    code, err = _run(capsys, images, *GRID, "--out", out, "--loss", "cauchy", "--loss-scale", "0.5")
    assert code == 0, err
    calib = json.loads(out.read_text())
    assert calib["frame_status"][2].startswith("rejected: no turntable turn of frame 1"), calib["frame_status"]
    assert calib["angles_deg"][2] is None and calib["frames_used"] == 3
    assert calib["off_homography"] == [0, 0, 0, 0]  # rendered dots: none off their homography
    # as in the clean run above: the bounds, with room
    assert calib["f_px"] == pytest.approx(truth["K"][0][0], rel=5e-3)
    assert calib["angles_deg"][3] == pytest.approx(truth["angles_deg"][3], abs=0.05)
