"""The calibration report as a user reads it (issue 17, item 3): lengths in mm, a hand-held page that
says so, a row and an overlay thumbnail per image, a coverage map with its warning, the solver's
internals last. Inputs are the synthetic, consistent results of test_report.py."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from test_report import H, W, dot_image, fake_calibration

from reconstruct.output.report import write_calibration_report
from reconstruct.output.report.calibration_figures import coverage, coverage_notes
from reconstruct.output.report.contract import parse_observations


def _report(html_path):
    return json.loads((html_path.parent / "report.json").read_text())


def with_images(tmp_path, calib, obs):
    """``calib`` naming one dot image per frame (``image_paths``), as calibrate-camera writes it."""
    paths = []
    for j in range(len(calib["angles_deg"])):
        paths.append(dot_image(tmp_path / f"img_{j:02d}.png", obs, j)["path"])
    return dict(calib, image_paths=paths, frame_status=["found" if a is not None else "skipped: no grid"
                                                        for a in calib["angles_deg"]],
                grid={"rows": 7, "cols": 7, "pitch_mm": 19.0, "dot_diameter_mm": 9.5})


def test_every_image_has_a_row_and_a_thumbnail(tmp_path):
    calib, obs, truth = fake_calibration(seed=2)
    calib = with_images(tmp_path, calib, obs)
    report = _report(write_calibration_report(tmp_path / "rep", calib, obs, truth))
    table = report["tables"][0]
    assert table["columns"] == ["frame", "image", "status", "dots found", "rejected", "RMS [px]"]
    rows = {r[0]: r for r in table["rows"]}
    assert len(rows) == 12
    assert rows[3][2:5] == ["skipped: no grid", "0 of 49", 0] and rows[3][5] is None  # NaN written null
    # observations 5 and 77 are in frames 0 and 1 (49 each), 200 in frame 5 (frame 3 is skipped)
    assert [rows[j][4] for j in (0, 1, 5)] == [1, 1, 1] and rows[2][3] == "49 of 49"
    e = obs["uv_predicted"] - obs["uv_observed"]
    sel = (obs["frame"] == 5) & ~obs["rejected"]
    assert rows[5][5] == pytest.approx(np.sqrt(np.mean(np.sum(e[sel] ** 2, 1))), rel=1e-12)
    gallery = {f["id"]: f for f in report["figures"]}["calib_thumbnails"]
    assert len(gallery["items"]) == 12
    for item in gallery["items"]:
        assert (tmp_path / "rep" / item["file"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert gallery["items"][0]["data"]["n_rejected"] == 1 and gallery["items"][3]["data"]["n_detections"] == 0
    page = (tmp_path / "rep" / "report.html").read_text()
    assert page.count('<div class="gallery">') == 1 and "img_11.png" in page


def test_lengths_are_millimetres():
    calib, obs, truth = fake_calibration()
    from reconstruct.output.report.table import CALIBRATION_ROWS, parameter_rows
    units = {r["name"]: r["unit"] for r in parameter_rows(calib, CALIBRATION_ROWS, truth)}
    assert units["distance"] == units["t"] == units["c"] == "mm" and "unit" not in units.values()


def test_a_hand_held_calibration_says_so(tmp_path):
    calib, obs, _ = fake_calibration(seed=3)
    used = sorted({int(j) for j in obs["frame"]})
    # free motion: every frame its own pose, no angles; the model's tilt stays at its start (0)
    calib.update(motion="free", angles_deg=[None] * 12, sigma={"f_px": 1.2},
                 rvecs=[[np.radians(135.0) + 0.1 * k, 0.0, 0.0] for k in range(len(used))],
                 tvecs=[[0.0, 0.0, 1000.0 + 10 * k] for k in range(len(used))],
                 history=[dict(h, tilt_deg=0.0, distance=1000.0) for h in calib["history"]])
    report = _report(write_calibration_report(tmp_path / "rep", calib, obs))
    assert report["title"] == "Hand-held camera calibration"
    assert any("Hand-held calibration" in n for n in report["notes"])
    figs = {f["id"]: f["data"] for f in report["figures"]}
    assert "calib_angles" not in figs            # no turntable angles to mark as skipped
    assert "tilt_deg" not in figs["calib_convergence"] and "distance" not in figs["calib_convergence"]
    views = figs["calib_views"]
    assert views["frame"] == used
    # Rx(135 deg + 0.1 k): the target normal is 45 deg - 0.1 k rad off the optical axis
    expected = [abs(180.0 - np.degrees(np.radians(135.0) + 0.1 * k)) for k in range(len(used))]
    assert views["view_angle_deg"] == pytest.approx(expected, abs=1e-9)
    assert views["distance_mm"] == pytest.approx([1000.0 + 10 * k for k in range(len(used))], abs=1e-9)


def test_the_solver_internals_come_last_and_alone(tmp_path):
    calib, obs, truth = fake_calibration(seed=4)
    report = _report(write_calibration_report(tmp_path / "rep", calib, obs, truth))
    figs = [f["id"] for f in report["figures"]]
    assert figs[-1] == "calib_solver" and figs[0] == "calib_coverage"
    data = {f["id"]: f["data"] for f in report["figures"]}
    assert "mu" in data["calib_solver"] and "cost" in data["calib_solver"]
    assert "mu" not in data["calib_convergence"] and "cost" not in data["calib_convergence"]
    assert "f_px" in data["calib_convergence"] and "rms_px" in data["calib_convergence"]


def _square_obs(half_w, half_h, frames=1):
    """Detections on a rectangle centred in a W x H image, ``2 half_w x 2 half_h`` px."""
    g = np.stack(np.meshgrid(np.linspace(-half_w, half_w, 7), np.linspace(-half_h, half_h, 7)), -1).reshape(-1, 2)
    uv = g + [(W - 1) / 2, (H - 1) / 2]
    n = len(uv)
    return parse_observations({"frame": np.repeat(np.arange(frames), n), "point": np.tile(np.arange(n), frames),
                               "uv_observed": np.tile(uv, (frames, 1)), "uv_predicted": np.tile(uv, (frames, 1)),
                               "rejected": np.zeros(n * frames, bool)})


def test_coverage_measures_the_seen_area_and_warns():
    # a centred 320 x 240 rectangle: a quarter of 640 x 480; the 4-px mask cells round each edge by
    # at most one cell, 4 px of 320, so 3 % is enough
    cov = coverage(_square_obs(160, 120), (W, H), 1)
    assert cov["covered_fraction"] == pytest.approx(0.25, rel=0.03)
    assert cov["reach_fraction"] == pytest.approx(0.5, rel=1e-9)  # its corner is half-way to the image corner
    assert cov["span_px"] == pytest.approx([320, 240])
    # the demo: a grid 120 x 55 px across in a 640 x 480 image
    small = coverage(_square_obs(60, 27.5), (W, H), 1)
    notes = coverage_notes(small, (W, H), ["distortion"])
    assert len(notes) == 1 and "120 × 55 px" in notes[0] and "distortion is extrapolated" in notes[0]
    wide = coverage(_square_obs(300, 220), (W, H), 1)
    assert wide["covered_fraction"] > 0.8 and coverage_notes(wide, (W, H), []) == []


def test_rejected_points_are_drawn_where_they_were_detected(tmp_path):
    """The overlay thumbnail of a frame puts the rejected marker on the detected dot (a dark pixel of
    the image), joined to its reprojection."""
    calib, obs, truth = fake_calibration(seed=5)
    calib = with_images(tmp_path, calib, obs)
    report = _report(write_calibration_report(tmp_path / "rep", calib, obs, truth))
    gallery = {f["id"]: f for f in report["figures"]}["calib_thumbnails"]["items"]
    for k in np.flatnonzero(obs["rejected"]):
        j = int(obs["frame"][k])
        u, v = obs["uv_observed"][k]
        image = cv2.imread(str(tmp_path / f"img_{j:02d}.png"), cv2.IMREAD_GRAYSCALE)
        assert image[int(round(v)), int(round(u))] < 100  # dot_image drew the detection there
        thumb = cv2.imread(str(tmp_path / "rep" / f"calib_thumb_{j:03d}.png"))
        magenta = (thumb[:, :, 1] < 80) & (thumb[:, :, 0] > 180) & (thumb[:, :, 2] > 180)  # BGR
        assert magenta.sum() > 5
        ys, xs = np.nonzero(magenta)
        # the thumbnail maps its view (the box around all detections) onto the figure: the magenta
        # pixels' centre lies at the detection's place in that view, give or take the title and the
        # figure's margins (a few per cent) and the 6 px to the reprojection the line joins
        u0, u1, v0, v1 = gallery[j]["data"]["view_px"]
        assert u0 < u < u1 and v0 < v < v1
        fx, fy = xs.mean() / thumb.shape[1], ys.mean() / thumb.shape[0]
        assert abs(fx - (u - u0) / (u1 - u0)) < 0.08 and abs(fy - (v - v0) / (v1 - v0)) < 0.12
