"""Reports: files, numbers shown, bad input, atomic writing. Inputs are synthetic, consistent dicts."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

from reconstruct.output.report import write_calibration_report, write_scan_report
from reconstruct.output.report import plots
from reconstruct.output.report.page import GENERATOR, is_report_dir, write_report_dir
from reconstruct.output.report.stats import (angle_errors_deg, arrow_scale, per_frame_rms_px, rms_mismatch_note,
                                      rms_px)
from reconstruct.output.report.contract import parse_observations
from reconstruct.output.report.table import format_cell, format_number

SIGMA_PX = 0.3
W, H = 640, 480


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def project(K, R_cam_table, t_cam_table, c, theta_rad, p_in_obj):
    """Pinhole projection of (n, 3) object points at turntable angle theta, (n, 2) pixels."""
    p_in_cam = (p_in_obj - c) @ rot_z(theta_rad).T @ R_cam_table.T + t_cam_table
    uvw = p_in_cam @ K.T
    return uvw[:, :2] / uvw[:, 2:]


def fake_rig():
    K = np.array([[1200.0, 0, (W - 1) / 2], [0, 1200.0, (H - 1) / 2], [0, 0, 1]])
    # tilt 135 deg: the camera looks down at the table at 45 deg (docs/conventions.md)
    return K, rot_x(np.radians(135.0)), np.array([0.0, 0.0, 1000.0]), np.array([5.0, -3.0, 0.0])


def fake_calibration(seed=0, n_frames=12, skipped=3, offset_deg=7.0, angle_noise_deg=0.05):
    """A calibration result whose estimate is the truth, observations with Gaussian noise SIGMA_PX,
    frame ``skipped`` skipped, the recovered angles off by a common ``offset_deg`` plus noise."""
    rng = np.random.default_rng(seed)
    K, R, t, c = fake_rig()
    g = np.arange(-3, 4) * 19.0
    grid = np.array([[x, y, 0.0] for y in g for x in g])
    truth_deg = np.arange(n_frames) * 10.0
    frames, points, uv_obs, uv_pred = [], [], [], []
    for j in range(n_frames):
        if j == skipped:
            continue
        uv = project(K, R, t, c, np.radians(truth_deg[j]), grid)
        frames.append(np.full(len(grid), j))
        points.append(np.arange(len(grid)))
        uv_pred.append(uv)
        uv_obs.append(uv + rng.normal(0, SIGMA_PX, uv.shape))
    obs = {"frame": np.concatenate(frames), "point": np.concatenate(points),
           "uv_observed": np.concatenate(uv_obs), "uv_predicted": np.concatenate(uv_pred)}
    rejected = np.zeros(len(obs["frame"]), bool)
    rejected[[5, 77, 200]] = True
    obs["uv_observed"][rejected] += 6.0  # outliers the robust pass rejected
    obs["rejected"] = rejected
    est_deg = truth_deg + offset_deg + rng.normal(0, angle_noise_deg, n_frames)
    angles = [None if j == skipped else float(a) for j, a in enumerate(est_deg)]
    used = ~rejected
    e = obs["uv_predicted"][used] - obs["uv_observed"][used]
    history = [{"iteration": i, "round": int(i >= 5), "cost": 1e4 * 0.1 ** i + 100.0,
                "rms_px": 5.0 * 0.5 ** i + 0.42, "mu": 1e4 * 3.0 ** i, "f_px": 1200 + 300 * 0.4 ** i,
                "accepted": True} for i in range(7)]
    calib = {
        "projection": "P1", "K": K.tolist(), "f_px": 1200.0, "cx": K[0, 2], "cy": K[1, 2],
        "dist": [0.0, 0.0, 0.0, 0.0, 0.0], "image_size": [W, H], "R_cam_table": R.tolist(),
        "t": t.tolist(), "c": c.tolist(), "tilt_deg": 135.0, "distance": 1000.0,
        "angles_deg": angles, "rms_px": rms_px(e), "sigma": {"f_px": 1.234, "tilt_deg": 0.0123,
                                                            "c": [0.5, 0.5, None],
                                                            "angles_deg": [None if a is None else 0.05
                                                                           for a in angles]},
        "frames_used": n_frames - 1, "iterations": 6, "history": history,
        "status": "converged", "message": "relative cost decrease below 1e-10"}
    truth = {"angles_deg": truth_deg.tolist(), "K": K.tolist(), "tilt_deg": 135.0,
             "distance": 1000.0, "c": c.tolist()}
    return calib, obs, truth


def dot_image(path, obs, frame):
    """A grey image with a dark dot at every observation of ``frame``."""
    img = np.full((H, W), 230, np.uint8)
    sel = obs["frame"] == frame
    for u, v in obs["uv_observed"][sel]:
        cv2.circle(img, (int(round(u)), int(round(v))), 4, 30, -1)
    cv2.imwrite(str(path), img)
    return {"path": str(path), "frame": frame}


def img_sources(html_text):
    return re.findall(r'<img src="([^"]+)"', html_text)


def load_strict_json(path):
    def no_constant(name):
        raise AssertionError(f"report.json holds {name}, which is not JSON")
    with open(path) as f:
        return json.load(f, parse_constant=no_constant)


@pytest.fixture(scope="module")
def calibration_report(tmp_path_factory):
    """One calibration report of ``fake_calibration(seed=1)`` with a frame image, shared by the
    tests that only read it."""
    base = tmp_path_factory.mktemp("calib")
    calib, obs, truth = fake_calibration(seed=1)
    frame_image = dot_image(base / "frame0.png", obs, 0)
    html_path = write_calibration_report(base / "rep", calib, obs, truth, frame_image)
    return base, html_path, obs


def test_calibration_report_files_and_links(calibration_report):
    base, html_path, _ = calibration_report
    out = base / "rep"
    assert html_path == out / "report.html"
    report = load_strict_json(out / "report.json")
    srcs = img_sources(html_path.read_text())
    assert srcs == [f["file"] for f in report["figures"]]
    assert [f["id"] for f in report["figures"]] == [  # what a user reads first, the solver's internals last
        "calib_coverage", "calib_angles", "calib_frame_rms", "calib_residual_vectors",
        "calib_residual_histogram", "calib_overlay", "calib_convergence", "calib_solver"]
    for src in srcs:
        assert "/" not in src and (out / src).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in out.iterdir()) == sorted(srcs + ["report.html", "report.json"])
    assert not [p for p in base.iterdir() if p.name.startswith(".")]  # no temporary folders left
    # rms_px agrees with the observations, frame image given; the 7x7 grid ~140 px across a 640x480
    # image covers little of it (tests/test_report_calibration.py)
    assert len(report["notes"]) == 1 and "covers little of the image" in report["notes"][0]
    assert "1200.0 ± 1.2" in html_path.read_text()


def test_calibration_report_numbers_match_the_injected_noise(calibration_report):
    base, _, obs = calibration_report
    report = load_strict_json(base / "rep" / "report.json")
    figs = {f["id"]: f["data"] for f in report["figures"]}
    per_frame = np.array([np.nan if v is None else v for v in figs["calib_frame_rms"]["rms_px"]])
    assert np.isnan(per_frame[3]) and figs["calib_frame_rms"]["count"][3] == 0  # the skipped frame
    used = ~obs["rejected"]
    e = obs["uv_predicted"] - obs["uv_observed"]
    for j in (0, 5, 11):
        sel = used & (obs["frame"] == j)
        assert per_frame[j] == pytest.approx(np.sqrt(np.mean(np.sum(e[sel] ** 2, 1))), rel=1e-12)
    # radial RMS of 2D Gaussian noise is sqrt(2) sigma; with 536 observations its relative spread is
    # about 1/sqrt(4 N) = 2 %, so 8 % is four standard deviations
    assert figs["calib_frame_rms"]["overall_rms_px"] == pytest.approx(np.sqrt(2) * SIGMA_PX, rel=0.08)
    hist = figs["calib_residual_histogram"]
    for k in ("rms_u_px", "rms_v_px"):  # per component: sigma, relative spread 1/sqrt(2 N) = 3 %
        assert hist[k] == pytest.approx(SIGMA_PX, rel=0.12)
    angles = figs["calib_angles"]
    # 11 frames with 0.05 deg noise: the mean offset has a spread of 0.015 deg, 0.06 is 4 of them
    assert angles["offset_deg"] == pytest.approx(7.0, abs=0.06)
    assert angles["n"] == 11 and angles["error_deg"][3] is None
    assert angles["sigma_deg"][3] is None and angles["sigma_deg"][0] == 0.05
    # the RMS of 11 draws of 0.05 deg about their mean: chi with 10 degrees of freedom puts it within
    # [0.5, 2] times 0.05 with probability above 0.999
    assert 0.025 < angles["rms_deg"] < 0.1
    overlay = figs["calib_overlay"]
    assert overlay["frame"] == 0 and overlay["n_detections"] == 49


def test_angle_errors_are_gauge_invariant_and_wrap():
    truth = np.array([350.0, 0.0, 10.0, np.nan])
    est = np.array([-5.0 + 1e-3, 5.0, 15.0 - 1e-3, 20.0])  # truth + 5 deg across the 360 wrap
    err = angle_errors_deg(est, truth)
    assert err["offset_deg"] == pytest.approx(5.0, abs=1e-3)
    assert err["n"] == 3 and np.isnan(err["error_deg"][3])
    assert np.all(np.abs(err["error_deg"][:3]) < 2e-3)  # the injected 1e-3 deg, nothing from wrapping


def test_per_frame_rms_and_arrow_scale():
    obs = parse_observations({"frame": [0, 0, 2], "point": [0, 1, 0],
                              "uv_observed": [[0, 0], [1, 1], [2, 2]],
                              "uv_predicted": [[3, 4], [1, 1], [np.nan, 2]],
                              "rejected": [False, False, False]})
    rms, count = per_frame_rms_px(obs, 3)
    assert rms[0] == pytest.approx(np.sqrt(25 / 2)) and np.isnan(rms[1]) and np.isnan(rms[2])
    assert count.tolist() == [2, 0, 0]  # the unpredictable observation is not used
    assert arrow_scale(np.array([[0.5, 0.0]]), 640) == 50.0  # 0.04 * 640 / 0.5 = 51.2 -> 50


def test_number_formatting():
    assert format_number(1234.5678, 0.0123) == "1234.568 ± 0.012"
    assert format_number(0.000123456, None) == "0.000123456"
    assert format_number(7, None) == "7"
    assert format_number(319.5, 0.0) == "319.5 (fixed)"
    assert format_number(None) == "—"
    assert format_cell([1.0, 2.5], [0.11, None]) == "[1.00 ± 0.11, 2.5]"
    assert format_cell("P2") == "P2"


def test_image_extent_puts_pixel_centres_on_integers():
    assert plots.image_extent((W, H)) == (-0.5, W - 0.5, H - 0.5, -0.5)


@pytest.mark.parametrize("change, message", [
    (lambda c, o: c.pop("history"), "history"),
    (lambda c, o: c.pop("f_px"), "f_px"),
    (lambda c, o: c.update(image_size=[640]), "image_size"),
    (lambda c, o: o.update(uv_observed=o["uv_observed"][:, :1]), "uv_observed"),
    (lambda c, o: o.update(frame=o["frame"] + 20), "frames"),
    (lambda c, o: c.update(history=[{"iteration": 0}]), "cost"),
    (lambda c, o: o.pop("rejected"), "rejected"),
])
def test_bad_calibration_input_raises(tmp_path, change, message):
    calib, obs, _ = fake_calibration()
    change(calib, obs)
    with pytest.raises(ValueError, match=message):
        write_calibration_report(tmp_path / "rep", calib, obs)
    assert not (tmp_path / "rep").exists()


def test_frame_image_of_the_wrong_size_raises(tmp_path):
    calib, obs, _ = fake_calibration()
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match="expected image_size 640x480"):
        write_calibration_report(tmp_path / "rep", calib, obs,
                                 frame_image={"path": str(tmp_path / "small.png"), "frame": 0})


def test_out_dir_is_replaced_atomically_and_never_clobbers(tmp_path):
    calib, obs, _ = fake_calibration()
    other = tmp_path / "data"
    other.mkdir()
    (other / "tracks.csv").write_text("frame,track,u,v\n")
    with pytest.raises(ValueError, match="does not hold a report"):
        write_calibration_report(other, calib, obs)
    assert [p.name for p in other.iterdir()] == ["tracks.csv"]
    with pytest.raises(ValueError, match="would replace the input"):
        write_calibration_report(tmp_path, calib, obs,
                                 frame_image=dot_image(other / "frame.png", obs, 0))

    def build(n_files):
        def write(tmp):
            for i in range(n_files):
                (tmp / f"f{i}.png").write_bytes(b"png")
            return [{"id": f"f{i}", "file": f"f{i}.png", "title": "t", "caption": "c", "data": {}}
                    for i in range(n_files)]
        return write

    def broken(tmp):
        (tmp / "half.png").write_bytes(b"half")
        raise RuntimeError("figure failed")

    out = tmp_path / "rep"
    report = {"generator": GENERATOR, "kind": "test", "title": "t"}
    write_report_dir(out, report, build(2))
    first = (out / "report.json").read_text()
    with pytest.raises(RuntimeError, match="figure failed"):
        write_report_dir(out, report, broken)
    assert (out / "report.json").read_text() == first  # the previous report is intact
    assert sorted(p.name for p in out.iterdir()) == ["f0.png", "f1.png", "report.html", "report.json"]
    write_report_dir(out, report, build(1))  # a report folder is replaced as a whole
    assert is_report_dir(out)
    assert sorted(p.name for p in out.iterdir()) == ["f0.png", "report.html", "report.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "rep"]  # no temporary folders


def test_rms_mismatch_is_noted():
    assert rms_mismatch_note(0.4175, 0.41752) is None  # rounding
    assert "differs" in rms_mismatch_note(99.0, 0.42)
    assert "differs" in rms_mismatch_note(float("nan"), 0.42)
    assert rms_mismatch_note(None, 0.42) is None and rms_mismatch_note(1.0, float("nan")) is None


def test_degenerate_result_still_reports_its_status(tmp_path):
    calib, obs, _ = fake_calibration()
    obs["uv_predicted"] = np.full_like(obs["uv_predicted"], np.nan)
    calib.update(status="degenerate", message="normal equations singular", rms_px=float("nan"),
                 history=calib["history"][:1], sigma={})
    html_path = write_calibration_report(tmp_path / "rep", calib, obs)
    text = html_path.read_text()
    assert 'class="status bad"' in text and "degenerate" in text
    report = load_strict_json(tmp_path / "rep" / "report.json")
    assert report["status"] == "degenerate"
    assert {f["id"]: f["data"] for f in report["figures"]}["calib_frame_rms"]["overall_rms_px"] is None


def fake_scan(seed=0, n_points=60, n_frames=8):
    """A scan whose estimate is the truth under a similarity (the gauge), noisy observations."""
    rng = np.random.default_rng(seed)
    K, R, t, c = fake_rig()
    d = rng.normal(size=(n_points, 3))
    truth_pts = 50.0 * d / np.linalg.norm(d, axis=1, keepdims=True) + [0.0, 0.0, 50.0]
    theta = np.radians(np.arange(n_frames) * 2.0)
    # the gauge of a turntable scan: a scale, a turn about the axis and a shift along it
    s, Rg, tg = 0.02, rot_z(0.7), np.array([0.0, 0.0, 3.0])
    est_pts = s * truth_pts @ Rg.T + tg
    frames, tracks, uv_obs = [], [], []
    for j in range(n_frames):
        uv = project(K, R, t, c, theta[j], truth_pts)
        frames.append(np.full(n_points, j))
        tracks.append(np.arange(n_points))
        uv_obs.append(uv + rng.normal(0, SIGMA_PX, uv.shape))
    uv_pred = np.concatenate([project(K, R, t, c, a, truth_pts) for a in theta])
    obs = {"frame": np.concatenate(frames), "point": np.concatenate(tracks),
           "uv_observed": np.concatenate(uv_obs), "uv_predicted": uv_pred,
           "rejected": np.zeros(n_frames * n_points, bool)}
    history = [{"iteration": i, "cost": 1e3 * 0.2 ** i + 1, "rms_px": 3 * 0.5 ** i + 0.42,
                "error_3d_similarity": 10 * 0.6 ** i + 0.1, "error_3d_affine": 8 * 0.6 ** i + 0.08}
               for i in range(8)]
    centres = np.array([rot_z(a).T @ (-R.T @ t) + c for a in theta]) * s @ Rg.T + tg
    scan = {"angles_deg": np.degrees(theta).tolist(), "c": (s * Rg @ c + tg).tolist(),
            "tilt_deg": 135.0,
            "rms_px": rms_px(uv_pred - obs["uv_observed"]), "iterations": 7, "history": history,
            "points": [{"track": int(i), "xyz": p.tolist()} for i, p in enumerate(est_pts)],
            "image_size": [W, H], "status": "converged"}
    segments = np.stack([est_pts[:10], est_pts[10:20]], axis=1)
    truth = {"points": truth_pts.tolist(), "angles_deg": np.degrees(theta).tolist()}
    return scan, obs, segments, centres, truth


def test_scan_report_renders_and_aligns_truth(tmp_path):
    scan, obs, segments, centres, truth = fake_scan()
    html_path = write_scan_report(tmp_path / "rep", scan, obs, segments, centres, truth)
    out = tmp_path / "rep"
    report = load_strict_json(out / "report.json")
    ids = [f["id"] for f in report["figures"]]
    assert ids == ["scan_side", "scan_top", "scan_cameras", "scan_view3d", "scan_tracks",
                   "scan_convergence", "scan_frame_rms", "scan_residual_histogram",
                   "scan_residual_vectors", "scan_angles"]
    assert img_sources(html_path.read_text()) == [f["file"] for f in report["figures"]
                                                  if f["file"].endswith(".png")]
    assert '<iframe src="view3d.html"' in html_path.read_text()
    # the estimate is an exact similarity of the truth, so the displayed truth lands on it
    assert report["figures"][0]["data"]["truth_rms"] < 1e-9 * 50
    for view in ("side", "top", "cameras"):
        img = cv2.imread(str(out / f"scan_{view}.png"))
        assert img is not None and img.shape[0] > 100
        b, g, r = (img[..., k].astype(int) for k in range(3))
        blue = np.sum((b > 150) & (r < 120))  # royalblue points
        assert blue > 20, f"no points visible in the {view} view"
    img = cv2.imread(str(out / "scan_cameras.png"))
    red = np.sum((img[..., 2] > 200) & (img[..., 1] < 60) & (img[..., 0] < 60))
    assert red > 20  # camera centres drawn


def test_scan_report_colours_surface_and_table_plane(tmp_path):
    scan, obs, segments, centres, truth = fake_scan()
    xyz = np.array([p["xyz"] for p in scan["points"]])
    colours = np.tile([230, 40, 40], (len(xyz), 1))            # red points
    surface = (xyz[:4] + [0.0, 0.0, 0.5], np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]]), None)
    # without a calibration the table plane's height is unknown: no disk
    write_scan_report(tmp_path / "guess", scan, obs, point_colours=colours, surface=surface)
    data = load_strict_json(tmp_path / "guess" / "report.json")["figures"][0]["data"]
    assert data["table_z"] is None and data["disk_radius"] is None and data["unit"] == "arbitrary units"
    # with one, at the table plane z = c_z, or under the object where that plane cuts it
    calibrated = dict(scan, camera_source="calib.json")
    write_scan_report(tmp_path / "calib", calibrated, obs, point_colours=colours, surface=surface)
    report = load_strict_json(tmp_path / "calib" / "report.json")
    data = report["figures"][0]["data"]
    assert data["table_z"] == pytest.approx(min(scan["c"][2], xyz[:, 2].min()))
    assert data["disk_radius"] > 0 and data["unit"] == "calibration units"
    img = cv2.imread(str(tmp_path / "calib" / "scan_side.png"))
    red = np.sum((img[..., 2] > 180) & (img[..., 1] < 90) & (img[..., 0] < 90))
    assert red > 20                                          # the points in their colours
    page = (tmp_path / "calib" / "view3d.html").read_text()
    assert "mesh3d" in page and "rgb(230,40,40)" in page and "z (calibration units)" in page
    assert "https://" not in page.split("<script")[1][:200]   # the library is inlined, not fetched
    with pytest.raises(ValueError, match="point_colours"):
        write_scan_report(tmp_path / "bad", scan, obs, point_colours=colours[:3])


def test_bad_scan_input_raises(tmp_path):
    scan, obs, segments, centres, truth = fake_scan()
    with pytest.raises(ValueError, match=r"\(M, 2, 3\)"):
        write_scan_report(tmp_path / "rep", scan, obs, segments=segments[:, 0])
    scan["points"][3] = {"xyz": [0, 0, 0]}
    with pytest.raises(ValueError, match="track and xyz"):
        write_scan_report(tmp_path / "rep", scan, obs)
    assert not (tmp_path / "rep").exists()


def test_degenerate_scan_still_reports_its_status(tmp_path):
    scan, obs, _, _, truth = fake_scan()
    scan.update(points=[], status="failed", message="no initial structure", rms_px=float("nan"),
                history=scan["history"][:1])
    obs["uv_predicted"] = np.full_like(obs["uv_predicted"], np.nan)
    html_path = write_scan_report(tmp_path / "rep", scan, obs, truth=truth)
    assert 'class="status bad"' in html_path.read_text()
    report = load_strict_json(tmp_path / "rep" / "report.json")
    assert report["status"] == "failed" and any("truth not drawn" in n for n in report["notes"])


def test_status_colour_follows_usable():
    from reconstruct.output.report.page import render_html
    page = {"title": "t", "status": "ok", "usable": True}
    assert 'class="status ok"' in render_html(page)
    assert 'class="status bad"' in render_html(dict(page, status="converged", usable=False))
    assert 'class="status ok"' in render_html({"title": "t", "status": "max_iterations"})
    assert "&lt;b&gt;" in render_html({"title": "<b>", "status": None})  # text is escaped


def test_history_traces_and_breaks():
    from reconstruct.output.report.contract import history_breaks, history_traces
    history = [{"iteration": 0, "round": 0, "stage": 0, "cost": 4.0, "rms_px": 2.0, "accepted": True},
               {"iteration": 1, "round": 0, "stage": 0, "cost": 1.0, "rms_px": 1.0, "err3d_affine": 3.0},
               {"iteration": 1, "round": 0, "stage": 1, "cost": 2.0, "rms_px": None,
                "err3d_affine": 2.0}]
    traces = history_traces(history)
    assert list(traces) == ["iteration", "cost", "rms_px", "err3d_affine"]  # no bookkeeping keys
    assert np.isnan(traces["rms_px"][2]) and np.isnan(traces["err3d_affine"][0])
    assert history_breaks(history) == [1.0]  # the stage changes at the third entry
    _, data = plots.convergence_figure(history)
    assert data["solve_starts"] == [1.0] and "err3d_affine" in data


def test_truth_that_does_not_match_the_track_ids_is_not_drawn():
    from reconstruct.output.report.scan import UNRELATED_TRUTH, truth_in_estimate_frame
    scan, _, _, _, truth = fake_scan(seed=2)
    track = np.array([p["track"] for p in scan["points"]])
    xyz = np.array([p["xyz"] for p in scan["points"]])
    truth_pts = np.asarray(truth["points"])
    aligned, rms, fraction = truth_in_estimate_frame(track, xyz, truth_pts)
    assert aligned is not None and fraction < 1e-9  # exact similarity
    shuffled = truth_pts[np.random.default_rng(0).permutation(len(truth_pts))]  # ids of a tracker
    aligned, rms, fraction = truth_in_estimate_frame(track, xyz, shuffled)
    # unrelated points align with a scale near 0: about the whole spread remains (60 points: the
    # chance correlation left is a few per cent)
    assert aligned is None and fraction > 0.9 > UNRELATED_TRUTH


def fake_segment_scan(seed=0, n_segments=20, n_frames=8, slide_px=4.0):
    """A segments-only scan (no point tracks): the truth's segments observed with noise SIGMA_PX
    across and along each endpoint, the reprojections on the true segments slid ``slide_px`` along
    them (a slide the perpendicular error must not see)."""
    scan, obs, _, centres, truth = fake_scan(seed, n_points=2 * n_segments, n_frames=n_frames)
    rng = np.random.default_rng(seed + 100)
    K, R, t, c = fake_rig()
    true_pts = np.asarray(truth["points"])
    ends = true_pts.reshape(n_segments, 2, 3)
    rows = []
    for j, a in enumerate(np.radians(scan["angles_deg"])):
        uv = project(K, R, t, c, a, ends.reshape(-1, 3)).reshape(n_segments, 2, 2)
        d = (uv[:, 1] - uv[:, 0]) / np.linalg.norm(uv[:, 1] - uv[:, 0], axis=1)[:, None]
        observed = uv + rng.normal(0, SIGMA_PX, uv.shape)
        predicted = uv + slide_px * d[:, None]
        rows.append((np.full(n_segments, j), np.arange(n_segments), observed, predicted))
    f, s, o, p = (np.concatenate(x) for x in zip(*rows))
    seg_obs = {"frame": f, "segment": s, "observed": o, "predicted": p,
               "rejected": np.zeros((len(f), 2), bool)}
    # independent of the report's code: distance of each predicted endpoint to the observed line
    # through both observed endpoints, |cross(b - a, p - a)| / |b - a|
    ab, ap = o[:, 1] - o[:, 0], p - o[:, :1]
    perp = np.abs(ab[:, None, 0] * ap[..., 1] - ab[:, None, 1] * ap[..., 0]) / np.linalg.norm(ab, axis=1)[:, None]
    est_ends = np.asarray([q["xyz"] for q in scan["points"]]).reshape(n_segments, 2, 3)
    scan.update(points=[], rms_px=float(np.sqrt(np.mean(perp ** 2))))
    empty = {"frame": np.zeros(0, int), "point": np.zeros(0, int), "uv_observed": np.zeros((0, 2)),
             "uv_predicted": np.zeros((0, 2)), "rejected": np.zeros(0, bool)}
    return scan, empty, seg_obs, est_ends, centres, {"angles_deg": truth["angles_deg"]}


def test_segment_scan_report_draws_segments_and_measures_across_the_line(tmp_path):
    scan, obs, seg_obs, ends, centres, truth = fake_segment_scan()
    html_path = write_scan_report(tmp_path / "rep", scan, obs, ends, centres, truth,
                                  segment_observations=seg_obs)
    report = load_strict_json(tmp_path / "rep" / "report.json")
    figures = {f["id"]: f["data"] for f in report["figures"]}
    # no point tracks: no point figures; the segment figures instead
    assert list(figures) == ["scan_side", "scan_top", "scan_cameras", "scan_view3d", "scan_segments",
                             "scan_convergence", "scan_segment_residuals", "scan_angles"]
    assert img_sources(html_path.read_text()) == [f["file"] for f in report["figures"]
                                                  if f["file"].endswith(".png")]
    # scan['rms_px'] is the perpendicular RMS computed independently: no mismatch note
    assert report["notes"] == []
    perp = figures["scan_segment_residuals"]["overall_rms_px"]
    # the 4 px slide along the lines is not counted; what is left is the injected noise (320
    # endpoint distances: the RMS of 320 normal draws is within ~4 % of sigma, 15 % is 3.5 sd)
    assert abs(perp - SIGMA_PX) < 0.15 * SIGMA_PX
    assert figures["scan_segments"]["n_segments"] == 20
    for view in ("side", "top"):
        img = cv2.imread(str(tmp_path / "rep" / f"scan_{view}.png"))
        orange = np.sum((img[..., 2] > 200) & (img[..., 1] > 100) & (img[..., 1] < 180) & (img[..., 0] < 60))
        assert orange > 50, f"no segments drawn in the {view} view"
    rows = {r["name"]: r["value"] for r in report["table"]}
    assert rows["n_segments"] == 20 and rows["n_points"] == 0


def test_bad_segment_observations_raise(tmp_path):
    scan, obs, seg_obs, ends, centres, truth = fake_segment_scan()
    with pytest.raises(ValueError, match=r"segment_observations\['rejected'\] must have shape"):
        write_scan_report(tmp_path / "rep", scan, obs, ends,
                          segment_observations=dict(seg_obs, rejected=seg_obs["rejected"][:, 0]))
    seg_obs["observed"][3, 1] = seg_obs["observed"][3, 0]
    with pytest.raises(ValueError, match="zero-length"):
        write_scan_report(tmp_path / "rep", scan, obs, ends, segment_observations=seg_obs)
    assert not (tmp_path / "rep").exists()
