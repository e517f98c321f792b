"""calibrate-camera --target: a rendered ChArUco sequence through the one solver, BoofCV's real
chessboard and circle-grid photos (skipped where absent), and the targets' bad input."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.cli import main
from calib.target import CharucoBoard
from tests.helpers_targets import charuco_picture, look_at_homography, render

REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "boofcv_sony_dsc_hx5v"
SIZE = (640, 480)
F_PX = 600.0


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def test_charuco_sequence_calibrates_through_the_one_solver(tmp_path, capsys):
    board = CharucoBoard(5, 7, 30.0, 22.0, "5X5_100")
    pic = charuco_picture(board, 10.0)
    views = [(25.0, 0.0, (0, 0)), (-30.0, 20.0, (20, -10)), (35.0, -25.0, (-20, 10)),
             (-20.0, 60.0, (-90, 0))]  # the last one partly out of view
    for k, (tilt, turn, shift) in enumerate(views):
        H = look_at_homography(F_PX, SIZE, tilt, 380.0, turn, shift)
        (tmp_path / "images").mkdir(exist_ok=True)
        cv2.imwrite(str(tmp_path / "images" / f"view{k}.png"), render(pic, 10.0, H, SIZE, noise=2.0, seed=k))
    out = tmp_path / "calib.json"
    code, err = _run(capsys, tmp_path / "images", "--target", "charuco", "--dictionary", "5X5_100", "--grid", "5x7",
                     "--pitch", "30mm", "--marker-size", "22mm", "--motion", "free", "--out", out)
    assert code == 0, err
    calib = json.loads(out.read_text())
    assert calib["target"] == "charuco" and calib["frames_used"] == 4
    # f from 4 views, the principal point fixed at the truth's: measured +0.12 px, sigma 0.51 px;
    # 3 px is 6 sigma
    assert abs(calib["f_px"] - F_PX) < 3.0, calib["f_px"]


@pytest.mark.parametrize("argv, message", [
    (["--target", "charuco", "--grid", "5x7", "--pitch", "30mm"], "--dictionary"),
    (["--target", "charuco", "--dictionary", "5X5_99", "--grid", "5x7", "--pitch", "30mm"], "dictionary"),
    (["--target", "asymmetric-circles", "--grid", "4x11", "--pitch", "10mm"], "odd number of rows"),
    (["--target", "chessboard", "--grid", "1x6", "--pitch", "30mm"], "grid"),
    (["--target", "charuco", "--dictionary", "4X4_50", "--grid", "20x20", "--pitch", "30mm"], "markers"),
])
def test_bad_target_input_is_one_line_exit_2(tmp_path, capsys, argv, message):
    cv2.imwrite(str(tmp_path / "a.png"), np.full((48, 64), 200, np.uint8))
    out = tmp_path.parent / f"{tmp_path.name}.json"
    code, err = _run(capsys, tmp_path, *argv, "--out", out)
    assert code == 2 and len(err.strip().splitlines()) == 1 and message in err, err
    assert not out.exists()


def _real(name):
    folder = REALDATA / name
    if not folder.is_dir():
        pytest.skip(f"real data not found at {folder}")
    return folder


def test_boofcv_chessboard_13_of_13(tmp_path, capsys):
    """The contract: calibrate-camera DIR --target chessboard --grid 4x6 --pitch 30mm --motion free
    --model opencv --out calib.json."""
    folder = _real("Sony_DSC-HX5V_Chess")
    out = tmp_path / "calib.json"
    code, err = _run(capsys, folder, "--target", "chessboard", "--grid", "4x6", "--pitch", "30mm",
                     "--motion", "free", "--model", "opencv", "--out", out)
    assert code == 0, err
    calib = json.loads(out.read_text())
    assert calib["frames_used"] == 13 and calib["frame_status"] == ["found"] * 13
    assert calib["target"] == "chessboard" and calib["model"] == "OPENCV"
    # BoofCV's own calibration (intrinsic.yaml, radial k1 k2 only): fx 701.01, fy 698.65; ours with
    # OpenCV's model (tangential terms too) gave fx 707.1, fy 705.2 (0.9 % higher), cx 310.1,
    # cy 242.1 against 308.5, 246.8; 2 % bounds the focal lengths
    assert abs(calib["fx"] / 701.01 - 1) < 0.02 and abs(calib["fy"] / 698.65 - 1) < 0.02, calib


def test_boofcv_circle_grid_6_of_6_with_findcirclesgrid(tmp_path, capsys):
    folder = _real("Sony_DSC-HX5V_CircleRegular")
    out = tmp_path / "calib.json"
    code, err = _run(capsys, folder, "--target", "circles", "--grid", "8x10", "--pitch", "25mm",
                     "--dot-diameter", "15mm", "--motion", "free", "--estimate-pp", "--distortion",
                     "k1k2", "--out", out)
    assert code == 0, err
    calib = json.loads(out.read_text())
    assert calib["frames_used"] == 6
