"""turntable-scan on real sequences, the cheap rows of bench/realdata.py (issue 14): no row usable
and wrong. Skipped where ../shared/realdata is absent."""

import importlib.util
import json
from pathlib import Path

import pytest

from reconstruct.scan.cli import EXIT_NOT_USABLE, EXIT_OK, main
from reconstruct.features.tracks import write_segments, write_tracks

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("realdata", ROOT / "bench" / "realdata.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


realdata = _bench()


def need(folder: Path):
    if not folder.is_dir():
        pytest.skip(f"real data not found at {folder}")


def inputs(tmp_path) -> Path:
    folder = tmp_path / "in"
    folder.mkdir()
    return folder


def scan(argv, tmp_path):
    out = tmp_path / "scan"
    code = main([str(a) for a in argv] + ["--out", str(out), "--quiet"])
    path = out / "scan.json"
    return code, json.loads(path.read_text()) if path.is_file() else None


def test_middlebury_ring_klt_with_the_camera_is_usable_and_right(tmp_path):
    need(realdata.RING)
    from reconstruct.features.images import list_images, read_images
    from reconstruct.scan.cli import track_images
    tracks = track_images(read_images(list_images(realdata.RING / "images"), eight_bit=True), "klt",
                          False, realdata.RING)
    d = inputs(tmp_path)
    write_tracks(d / "tracks.csv", tracks)
    (d / "calib.json").write_text(json.dumps(realdata.ring_calib()))
    code, s = scan([d / "tracks.csv", "--calibration", d / "calib.json"], tmp_path)
    assert code == EXIT_OK and s["usable"], s["verdict"]["reasons"]
    r = realdata.score_angles(s["angles_deg"], s["sigma"]["angles_deg"], realdata.ring_truth_deg())
    # measured 0.096 deg RMS, 0.28 max over 47 steps (363.8 deg of 365.0): the gantry's own
    # calibration is the truth; 0.2 deg leaves room for the tracker's draw of corners
    assert r["wrong_steps"] == 0 and r["step_err_rms"] < 0.2 and r["frames_with_angle"] >= 44


def test_merton_points_from_the_two_view_start_are_within_five_percent(tmp_path):
    need(realdata.MERTON)
    d = inputs(tmp_path)
    write_tracks(d / "points.csv", realdata.merton_tracks())
    (d / "calib.json").write_text(json.dumps(realdata.merton_calib()))
    code, s = scan([d / "points.csv", "--calibration", d / "calib.json", "--mode", "free"], tmp_path)
    assert code == EXIT_OK and s["usable"]
    # measured 3.57 % of the size after a similarity (the flat start: 43.7 %, exit 0); the same
    # minimum as LM started at VGG's own reconstruction, whose cameras' K differ per view
    # (f 1094-1132 px, fx != fy by 1.3 %) where the scan has one square-pixel K
    assert realdata.score_3d(s)["err3d_points_pct"] < 5.0


def test_merton_lines_alone_are_not_called_usable(tmp_path):
    need(realdata.MERTON)
    d = inputs(tmp_path)
    write_segments(d / "lines.csv", realdata.merton_segments())
    (d / "calib.json").write_text(json.dumps(realdata.merton_calib()))
    code, s = scan(["--segments", d / "lines.csv", "--calibration", d / "calib.json", "--mode", "free"],
                   tmp_path)
    # the flat start ended 46-73 % of the size off, once exit 0: free motion of segments alone from
    # the flat start is refused (no_start), with scan.json kept for inspection
    assert code == EXIT_NOT_USABLE and s is not None and s["usable"] is False
    assert s["verdict"]["reasons"]


def test_middlebury_ring_every_other_frame_without_a_calibration_is_rolled_and_usable(tmp_path):
    need(realdata.RING)
    from reconstruct.features.images import list_images, read_images
    from reconstruct.scan.cli import track_images
    tracks = track_images(read_images(list_images(realdata.RING / "images")[::2], eight_bit=True),
                          "klt", False, realdata.RING)
    d = inputs(tmp_path)
    write_tracks(d / "tracks.csv", tracks)
    code, s = scan([d / "tracks.csv", "--image-size", "640x480"], tmp_path)
    # the axis lies sideways in these images: the upright guess is refused, the rolled one is not
    assert code == EXIT_OK and s["guess_rolls"][0]["status"] != "ok" and len(s["guess_rolls"]) >= 2
    r = realdata.score_angles(s["angles_deg"], s["sigma"]["angles_deg"], realdata.ring_truth_deg()[::2])
    # measured 0.22 deg RMS over 22 steps of 15.65 deg, camera estimated; the bar: no wrong step
    assert r["wrong_steps"] == 0 and r["step_err_rms"] < 0.5
