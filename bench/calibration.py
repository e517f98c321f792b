"""Calibration benchmarks (docs/calibrate-camera.md, docs/benchmarks.md).

    .venv/bin/python bench/calibration.py accuracy     # both rigs, 48 frames: ours vs OpenCV, 1 vs 48 frames, bias
    .venv/bin/python bench/calibration.py convergence  # figure 6a: f against iteration, P1 vs P2
    .venv/bin/python bench/calibration.py efficiency   # seeded noise draws vs the covariance (tracks and images)
    .venv/bin/python bench/calibration.py boofcv       # the real BoofCV dot photos, hand-held mode
    .venv/bin/python bench/calibration.py centres      # per-dot systematic centre error on rendered frames
    .venv/bin/python bench/calibration.py models       # camera models: BoofCV chessboard and dots vs OpenCV,
                                                       # cross-validation, a flat grid on a turntable
    .venv/bin/python bench/calibration.py speed        # dot pipeline vs cv2.findCirclesGrid per frame, CPU time

Each prints Markdown tables on stdout (and a JSON line per measurement on stderr with ``--json``).
Rigs: the paper's ``szeliski93-calib`` preset (7x7 grid, 19 mm pitch, 48 frames over 90 degrees,
f 1536 px, 59.4 in, tilt 117.9 degrees, a ~5 degree field of view) and a wide-angle 640x480 rig
(f 450 px, 300 mm, tilt 135 degrees), both rendered with sensor noise 0.5 grey levels.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from calib.calibrate import CalibrationOptions, GridObservations, calibrate, observe_images
from calib.detect import detect_dots
from calib.grid import label_grid
from calib.io import list_images, read_images
from calib.target import DotGrid
from reconstruct.geometry.rotations import quat_from_matrix, rz, tilt_deg_of_quat
from turntable_sim.presets import simulate

TARGET = DotGrid(7, 7, 19.0, 9.5)
RIGS = {"szeliski93-calib": {}, "wide 640x480": dict(f_px=450.0, distance=300.0, tilt_deg=135.0)}
IMAGE_NOISE = 0.5
BOOFCV_ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "boofcv_sony_dsc_hx5v"
BOOFCV = BOOFCV_ROOT / "Sony_DSC-HX5V_CircleRegular"
BOOFCV_CHESS = BOOFCV_ROOT / "Sony_DSC-HX5V_Chess"
#: BoofCV's own calibration of the chessboard photos (its intrinsic.yaml)
BOOFCV_CHESS_RESULT = {"fx": 701.01, "fy": 698.65, "cx": 308.46, "cy": 246.84}
EMIT_JSON = False


def emit(kind: str, **values) -> None:
    if EMIT_JSON:
        print(json.dumps({"kind": kind, **values},
                         default=lambda o: o.tolist() if isinstance(o, np.ndarray) else float(o)),
              file=sys.stderr)


def table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    for r in rows:
        out.append("| " + " | ".join(str(c) for c in r) + " |")
    return "\n".join(out)


def fmt(x, digits=4):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "–"
    if isinstance(x, (int, np.integer)):
        return str(x)
    return f"{x:.{digits}g}"


# -- errors against the truth -----------------------------------------------------------------------

def truth_uv(truth, key):
    return np.array([[p if p is not None else [np.nan, np.nan] for p in fr] for fr in truth[key]], float)


def errors_of(calib: dict, truth: dict) -> dict:
    """f, distance (relative, %), tilt (deg), angles RMS (deg, frames used)."""
    angles = np.array([np.nan if a is None else a for a in calib["angles_deg"]], float)
    ok = np.isfinite(angles)
    true_angles = np.array(truth["angles_deg"])[:len(angles)]
    return {"f_pct": 100 * (calib["f_px"] / truth["K"][0][0] - 1),
            "tilt_deg": calib["tilt_deg"] - truth["tilt_deg"],
            "distance_pct": 100 * (calib["distance"] / truth["distance"] - 1),
            "angles_rms_deg": float(np.sqrt(np.mean((angles[ok] - true_angles[ok]) ** 2)))}


def centre_error_px(uv, truth_centres):
    e = uv - truth_centres
    ok = np.isfinite(e[..., 0])
    return float(np.sqrt(np.mean(np.sum(e[ok] ** 2, axis=1)))), float(np.mean(np.abs(e[ok]).max(axis=1))) if ok.any() else np.nan


def corrected_uv(result) -> np.ndarray:
    """(n_images, n_dots, 2) the centres that went into the last solve (NaN elsewhere)."""
    out = np.full(result.observations.uv.shape, np.nan)
    out[result.frames_used[result.iframe], result.ipoint] = result.uv_measured - result.bias_px
    return out


# -- OpenCV ---------------------------------------------------------------------------------------------

def blob_detector(tuned: bool):
    params = cv2.SimpleBlobDetector_Params()
    if tuned:  # small, foreshortened dots: the defaults (area >= 25 px, inertia >= 0.1) drop them
        params.minArea, params.minInertiaRatio, params.minConvexity = 4.0, 0.05, 0.5
        params.minDistBetweenBlobs = 2.0
    return cv2.SimpleBlobDetector_create(params)


def opencv_detect(images, target: DotGrid, tuned: bool, reference_uv=None):
    """findCirclesGrid per image: (n_images, n_dots, 2) in our dot order (NaN where not found).

    OpenCV's dot order is its own and a symmetric grid has several valid ones; of the orderings
    related by the grid's symmetries the one nearest ``reference_uv`` (n_images, n_dots, 2; the true
    centres) is taken, else the first with z towards the camera. A result that fits no homography
    to a quarter of the dot spacing counts as not found.
    """
    uv = np.full((len(images), target.n_dots, 2), np.nan)
    detector = blob_detector(tuned)
    obj = target.points_in_obj()[:, :2]
    grid = np.arange(target.n_dots).reshape(target.rows, target.cols)
    orders = []
    for k in range(4):
        for flip in (False, True):
            g = np.rot90(grid, k)
            g = g[:, ::-1] if flip else g
            if g.shape == grid.shape:
                orders.append(g.reshape(-1))
    for j, im in enumerate(images):
        found, centres = cv2.findCirclesGrid(im, (target.cols, target.rows),
                                             flags=cv2.CALIB_CB_SYMMETRIC_GRID, blobDetector=detector)
        if not found:
            continue
        c = centres.reshape(-1, 2).astype(float)
        H, _ = cv2.findHomography(obj, c, 0)
        p = cv2.perspectiveTransform(obj[None], H)[0]
        spacing = np.min(np.linalg.norm(np.diff(p.reshape(target.rows, target.cols, 2), axis=1), axis=2))
        if np.sqrt(np.mean(np.sum((p - c) ** 2, axis=1))) > 0.25 * spacing:
            continue
        best = None
        for order in orders:
            cand = np.empty_like(c)
            cand[order] = c
            if reference_uv is not None:
                score = np.nanmean(np.sum((cand - reference_uv[j]) ** 2, axis=1))
            else:
                Ho, _ = cv2.findHomography(obj, cand, 0)
                q = cv2.perspectiveTransform(obj[:1][None], Ho)[0, 0]
                score = 0.0 if np.linalg.det(Ho[:2, :2] - np.outer(q, Ho[2, :2])) < 0 else 1.0
            if best is None or score < best[0]:
                best = (score, cand)
        uv[j] = best[1]
    return uv


def opencv_calibrate(uv, target: DotGrid, image_size, f_guess, free_pp_and_k=False):
    """calibrateCamera on the found frames; ours is P1 with the principal point fixed at the centre
    and no distortion, so the same model: fixed principal point and aspect ratio, no distortion
    (``free_pp_and_k``: principal point, k1, k2 free, no tangential, k3 fixed, as our free mode)."""
    frames = [j for j in range(len(uv)) if np.all(np.isfinite(uv[j]))]
    if not frames:
        return None
    obj = [target.points_in_obj().astype(np.float32) for _ in frames]
    img = [uv[j].astype(np.float32) for j in frames]
    W, H = image_size
    K0 = np.array([[f_guess, 0, (W - 1) / 2], [0, f_guess, (H - 1) / 2], [0, 0, 1]])
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST \
        | cv2.CALIB_FIX_K3
    if not free_pp_and_k:
        flags |= cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
    t0 = time.perf_counter()
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, (W, H), K0, np.zeros(5), flags=flags)
    return {"frames": frames, "rms": rms, "K": K, "dist": dist.ravel(), "rvecs": rvecs, "tvecs": tvecs,
            "time_s": time.perf_counter() - t0}


def opencv_errors(cv, truth) -> dict:
    """Errors of an OpenCV calibration on a turntable sequence with c = 0: frame j's pose is
    ``R_cam_table Rz(theta_j)``, so ``R_cam_table = R_j Rz(-theta_j)`` with the true angle of the first
    found frame (the gauge), ``distance = |t_j|`` and the angles relative to that frame."""
    j0 = cv["frames"][0]
    R = [cv2.Rodrigues(r)[0] for r in cv["rvecs"]]
    R_ct = R[0] @ rz(np.radians(-truth["angles_deg"][j0]))
    rel = [R[0].T @ Rj for Rj in R]
    theta = np.unwrap([np.arctan2(m[1, 0] - m[0, 1], m[0, 0] + m[1, 1]) for m in rel])
    angles = np.degrees(theta) + truth["angles_deg"][j0]
    true = np.array(truth["angles_deg"])[cv["frames"]]
    return {"f_pct": 100 * (cv["K"][0, 0] / truth["K"][0][0] - 1),
            "tilt_deg": float(tilt_deg_of_quat(quat_from_matrix(R_ct))) - truth["tilt_deg"],
            "distance_pct": 100 * (np.linalg.norm(cv["tvecs"][0]) / truth["distance"] - 1),
            "angles_rms_deg": float(np.sqrt(np.mean((angles - true) ** 2)))}


# -- sections ---------------------------------------------------------------------------------------------

def render(rig: dict, frames=48, seed=0, **kw):
    t0 = time.perf_counter()
    sim = simulate("grid", "szeliski93-calib", frames=frames, image_noise=IMAGE_NOISE, seed=seed,
                   **rig, **kw)
    return sim, time.perf_counter() - t0


def accuracy() -> None:
    rows, cv_rows, bias_rows, frame_rows = [], [], [], []
    for name, rig in RIGS.items():
        sim, t_render = render(rig)
        truth = sim.truth
        centres = truth_uv(truth, "centres_px")
        t0 = time.perf_counter()
        obs = observe_images(sim.images, TARGET)
        t_detect = time.perf_counter() - t0
        found = len(obs.frames_found())
        for projection in ("scaled", "pinhole"):
            t0 = time.perf_counter()
            res = calibrate(obs, CalibrationOptions(projection=projection))
            t_cal = time.perf_counter() - t0
            js = res.to_json()
            e = errors_of(js, truth)
            s = js["sigma"]
            rows.append([name, projection, f"{found}/48", fmt(e["f_pct"], 2), fmt(100 * s["f_px"] / js["f_px"], 2),
                         fmt(e["tilt_deg"], 2), fmt(s["tilt_deg"], 2), fmt(e["distance_pct"], 2),
                         fmt(100 * s["distance"] / js["distance"], 2), fmt(e["angles_rms_deg"], 2),
                         fmt(js["rms_px"], 3), js["rejected"], js["iterations"], f"{t_detect:.1f} + {t_cal:.1f}"])
            emit("accuracy", rig=name, projection=projection, errors=e, sigma=s, time_detect=t_detect,
                 time_calibrate=t_cal, rms=js["rms_px"])
            if projection == "pinhole":
                ours = (e, js, res, t_detect + t_cal)
        # eccentricity bias: raw detections and corrected centres against the true projected centres
        e_raw = centre_error_px(obs.uv, centres)
        e_cor = centre_error_px(corrected_uv(ours[2]), centres)
        plain = calibrate(obs, CalibrationOptions(projection="pinhole", correct_bias=False)).to_json()
        ep = errors_of(plain, truth)
        bias_rows.append([name, fmt(ours[1]["bias_passes"][-1]["max_bias_px"], 3), fmt(e_raw[0], 3),
                          fmt(e_cor[0], 3), fmt(ep["f_pct"], 2), fmt(ours[0]["f_pct"], 2),
                          fmt(ep["tilt_deg"], 2), fmt(ours[0]["tilt_deg"], 2),
                          fmt(ep["distance_pct"], 2), fmt(ours[0]["distance_pct"], 2)])
        # 1 frame against 48 (Table 1)
        one = GridObservations(TARGET, obs.image_size, obs.uv[:1], obs.status[:1])
        js1 = calibrate(one, CalibrationOptions(projection="pinhole")).to_json()
        e1 = errors_of(js1, truth)
        for label, jj, ee in (("1 frame", js1, e1), ("48 frames", ours[1], ours[0])):
            frame_rows.append([name, label, fmt(ee["f_pct"], 2), fmt(100 * jj["sigma"]["f_px"] / jj["f_px"], 2),
                               fmt(ee["tilt_deg"], 2), fmt(jj["sigma"]["tilt_deg"], 2),
                               fmt(ee["distance_pct"], 2), fmt(100 * jj["sigma"]["distance"] / jj["distance"], 2)])
        # OpenCV on the same images
        for tuned in (False, True):
            t0 = time.perf_counter()
            uv_cv = opencv_detect(sim.images, TARGET, tuned, reference_uv=centres)
            t_cv_detect = time.perf_counter() - t0
            n_cv = int(np.sum(np.all(np.isfinite(uv_cv[..., 0]), axis=1)))
            label = "OpenCV tuned blobs" if tuned else "OpenCV default"
            if n_cv == 0:
                cv_rows.append([name, label, f"0/48"] + ["–"] * 6 + [f"{t_cv_detect:.1f}"])
                continue
            cv = opencv_calibrate(uv_cv, TARGET, obs.image_size, f_guess=ours[1]["initial"]["f"])
            ec = opencv_errors(cv, truth)
            cv_rows.append([name, label, f"{n_cv}/48", fmt(centre_error_px(uv_cv, centres)[0], 3),
                            fmt(ec["f_pct"], 2), fmt(ec["tilt_deg"], 2), fmt(ec["distance_pct"], 2),
                            fmt(ec["angles_rms_deg"], 2), fmt(cv["rms"], 3),
                            f"{t_cv_detect:.1f} + {cv['time_s']:.2f}"])
            emit("opencv", rig=name, tuned=tuned, found=n_cv, errors=ec, time_detect=t_cv_detect,
                 time_calibrate=cv["time_s"])
        cv_rows.append([name, "ours (pinhole)", f"{found}/48", fmt(e_cor[0], 3), fmt(ours[0]["f_pct"], 2),
                        fmt(ours[0]["tilt_deg"], 2), fmt(ours[0]["distance_pct"], 2),
                        fmt(ours[0]["angles_rms_deg"], 2), fmt(ours[1]["rms_px"], 3), f"{ours[3]:.1f}"])
        print(f"<!-- {name}: rendering 48 frames took {t_render:.1f} s -->")
    print("### Accuracy, 48 frames, image noise 0.5 grey levels\n")
    print(table(["rig", "projection", "frames", "f err %", "σ f %", "tilt err °", "σ tilt °",
                 "dist err %", "σ dist %", "angles RMS °", "RMS px", "rejected", "iterations",
                 "time detect + calib s"], rows))
    print("\n### Against OpenCV (findCirclesGrid + calibrateCamera, same model: pp fixed, square pixels, no distortion)\n")
    print(table(["rig", "method", "frames found", "centre err px", "f err %", "tilt err °", "dist err %",
                 "angles RMS °", "RMS px", "time s"], cv_rows))
    print("\n### Eccentricity bias, before and after the correction (P1)\n")
    print(table(["rig", "max bias px", "centre err raw px", "centre err corrected px", "f err % raw",
                 "f err % corr", "tilt err ° raw", "tilt err ° corr", "dist err % raw", "dist err % corr"],
                bias_rows))
    print("\n### One frame against 48 (Table 1)\n")
    print(table(["rig", "frames", "f err %", "σ f %", "tilt err °", "σ tilt °", "dist err %", "σ dist %"],
                frame_rows))


def convergence() -> None:
    rows, traces = [], []
    for name, rig in RIGS.items():
        sim, _ = render(rig)
        obs = observe_images(sim.images, TARGET)
        f_true = sim.truth["K"][0][0]
        starts = [("homographies", None)] + [(f"f × {k:g}", k * f_true) for k in (0.25, 0.5, 2.0, 4.0)]
        for start, f_init in starts:
            for projection in ("scaled", "pinhole"):
                res = calibrate(obs, CalibrationOptions(projection=projection, f_init_px=f_init,
                                                        reject_sigma=None, correct_bias=False))
                h = res.passes[0].history
                f = np.array([e["f_px"] for e in h])
                settled = int(np.argmax(np.abs(f / f[-1] - 1) < 1e-3)) if np.any(np.abs(f / f[-1] - 1) < 1e-3) else None
                rows.append([name, start, projection, res.passes[0].iterations, settled,
                             fmt(100 * (f[-1] / f_true - 1), 2), res.passes[0].status])
                traces.append((name, start, projection, f[:12]))
                emit("convergence", rig=name, start=start, projection=projection,
                     iterations=res.passes[0].iterations, settled=settled, f_trace=f.tolist())
    print("### Convergence (figure 6a): LM iterations of the first solve, 48 frames\n")
    print(table(["rig", "start", "projection", "iterations to converge", "iterations until f within 0.1 %",
                 "final f err %", "status"], rows))
    print("\nf (px) against iteration:\n")
    n = max(len(t[3]) for t in traces)
    print(table(["rig", "start", "projection"] + [str(i) for i in range(n)],
                [[a, b, c] + [fmt(v, 6) for v in f] + [""] * (n - len(f)) for a, b, c, f in traces]))


def _efficiency_rows(name, draws_uv, truth, projection, correct_bias):
    errs, pred = [], []
    for uv in draws_uv:
        obs = GridObservations(TARGET, truth["image_size"], uv, ["found"] * len(uv))
        js = calibrate(obs, CalibrationOptions(projection=projection, correct_bias=correct_bias)).to_json()
        e = errors_of(js, truth)
        errs.append([e["f_pct"] * truth["K"][0][0] / 100, e["tilt_deg"], e["distance_pct"] * truth["distance"] / 100])
        pred.append([js["sigma"]["f_px"], js["sigma"]["tilt_deg"], js["sigma"]["distance"]])
    errs, pred = np.array(errs), np.array(pred)
    rms, sig = np.sqrt(np.mean(errs ** 2, axis=0)), np.mean(pred, axis=0)
    return rms, sig, np.mean(errs, axis=0)


def efficiency(draws: int, image_draws: int, image_frames: int, supersample: int = 4, rigs=tuple(RIGS),
               image_size=None, sheet_margin_mm=None) -> None:
    rows = []
    for name, rig in ((n, RIGS[n]) for n in rigs):
        truth = simulate("grid", "szeliski93-calib", frames=48, tracks_only=True, **rig).truth
        cen = truth_uv(truth, "centroids_px")
        sigma_px = 0.03  # about what the detector reaches on the 0.5-grey-level images
        uvs = [cen + np.random.default_rng(s).normal(0, sigma_px, cen.shape) for s in range(draws)]
        for projection in ("scaled", "pinhole"):
            rms, sig, mean = _efficiency_rows(name, uvs, truth, projection, True)
            rows.append([name, f"tracks, 48 frames, Gaussian {sigma_px} px", projection, draws]
                        + [f"{fmt(r, 3)} / {fmt(s, 3)} = {r / s:.2f}" for r, s in zip(rms, sig)])
            emit("efficiency", rig=name, source="tracks", projection=projection, rms=rms, sigma=sig, mean=mean)
        # images: every draw rendered afresh (only the sensor noise differs), detected and calibrated
        uvs, truth_i = [], None
        for s in range(image_draws):
            sim, _ = render(rig, frames=image_frames, seed=1000 + s, step_deg=90.0 / image_frames,
                            supersample=supersample, image_size=image_size, margin=sheet_margin_mm)
            truth_i = sim.truth
            uvs.append(observe_images(sim.images, TARGET).uv)
        if image_draws:
            rms, sig, mean = _efficiency_rows(name, uvs, truth_i, "pinhole", True)
            size = "" if image_size is None else f", {image_size[0]}x{image_size[1]} px"
            size += "" if sheet_margin_mm is None else f", sheet margin {sheet_margin_mm:g} mm"
            rows.append([name, f"images, {image_frames} frames, noise {IMAGE_NOISE} grey, supersample {supersample}{size}",
                         "pinhole", image_draws]
                        + [f"{fmt(r, 3)} / {fmt(s, 3)} = {r / s:.2f}" for r, s in zip(rms, sig)])
            emit("efficiency", rig=name, source="images", projection="pinhole", rms=rms, sigma=sig, mean=mean)
            rows.append([name, "  (mean error of the image draws)", "", "", fmt(mean[0], 3), fmt(mean[1], 3),
                         fmt(mean[2], 3)])
    print("### Statistical efficiency: RMS error over seeded draws / mean covariance σ\n")
    print(table(["rig", "data", "projection", "draws", "f px", "tilt °", "distance mm"], rows))


def centres(draws: int, supersample: int) -> None:
    """Per-dot systematic centre error: detections against the simulator's ellipse centres over
    8 frames through 90 degrees, the mean over ``draws`` noise draws per dot, its RMS over dots."""
    rows = []
    for name, rig in RIGS.items():
        errs = []
        for s in range(draws):
            sim, _ = render(rig, frames=8, seed=1000 + s, step_deg=90.0 / 8, supersample=supersample)
            errs.append(observe_images(sim.images, TARGET).uv - truth_uv(sim.truth, "centroids_px"))
        errs = np.array(errs)
        mean = np.nanmean(errs, axis=0)
        row_v = np.nanmean(mean[0].reshape(TARGET.rows, TARGET.cols, 2)[..., 1], axis=1)
        rows.append([name, supersample, draws, fmt(np.sqrt(np.nanmean(np.sum(mean ** 2, -1))), 3),
                     fmt(np.sqrt(np.nanmean(np.sum(np.nanvar(errs, axis=0), -1))), 3),
                     " ".join(f"{x:+.3f}" for x in row_v)])
        emit("centres", rig=name, supersample=supersample, draws=draws, mean_error=mean)
    print("### Per-dot systematic centre error (8 frames over 90 degrees, noise 0.5 grey)\n")
    print(table(["rig", "supersample", "draws", "RMS of per-dot mean px", "noise scatter px",
                 "frame 0 row means of v error px (rows 0..6)"], rows))


def boofcv() -> None:
    if not BOOFCV.is_dir():
        print(f"(BoofCV photos not found at {BOOFCV})")
        return
    target = DotGrid(8, 10, 25.0, 15.0)
    paths = list_images(BOOFCV)
    images = read_images(paths)
    t0 = time.perf_counter()
    obs = observe_images(images, target)
    t_detect = time.perf_counter() - t0
    rows = []
    for projection in ("pinhole", "scaled"):
        t0 = time.perf_counter()
        res = calibrate(obs, CalibrationOptions(projection=projection, motion="free", estimate_pp=True,
                                                distortion="k1k2"))
        t_cal = time.perf_counter() - t0
        js = res.to_json()
        s = js["sigma"]
        rows.append([f"ours ({projection})", f"{js['frames_used']}/{len(paths)}",
                     f"{js['f_px']:.1f} ± {s['f_px']:.1f}", f"{js['cx']:.1f} ± {s['cx']:.1f}",
                     f"{js['cy']:.1f} ± {s['cy']:.1f}", f"{js['dist'][0]:.3f} ± {s['dist'][0]:.3f}",
                     f"{js['dist'][1]:.3f} ± {s['dist'][1]:.3f}", fmt(js["rms_px"], 3), js["rejected"],
                     f"{t_detect:.1f} + {t_cal:.1f}"])
        emit("boofcv", projection=projection, calib={k: js[k] for k in ("f_px", "cx", "cy", "dist", "rms_px")},
             sigma=s, status=obs.status)
    gray = [im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in images]
    for tuned in (False, True):
        t0 = time.perf_counter()
        uv_cv = opencv_detect(gray, target, tuned)
        t_cv = time.perf_counter() - t0
        cv = opencv_calibrate(uv_cv, target, obs.image_size, f_guess=500.0, free_pp_and_k=True)
        label = "OpenCV tuned blobs" if tuned else "OpenCV default"
        if cv is None:
            rows.append([label, f"0/{len(paths)}"] + ["–"] * 7 + [f"{t_cv:.1f}"])
            continue
        K, d = cv["K"], cv["dist"]
        rows.append([label, f"{len(cv['frames'])}/{len(paths)}", f"{K[0, 0]:.1f}", f"{K[0, 2]:.1f}",
                     f"{K[1, 2]:.1f}", f"{d[0]:.3f}", f"{d[1]:.3f}", fmt(cv["rms"], 3), "–",
                     f"{t_cv:.1f} + {cv['time_s']:.2f}"])
    print("### Real photos: BoofCV Sony DSC-HX5V, 8x10 dots, 25 mm pitch, hand-held (`--motion free`)\n")
    print("frame status (ours): " + ", ".join(f"{p.name}: {s}" for p, s in zip(paths, obs.status)) + "\n")
    print(table(["method", "frames", "f px", "cx px", "cy px", "k1", "k2", "RMS px", "rejected", "time s"], rows))


def chessboard_observations(folder: Path, inner=(6, 4), square_mm=30.0):
    """``cv2.findChessboardCornersSB`` corners of every photo as :class:`GridObservations` of an
    ``inner`` (rows x cols) lattice (a DotGrid stands for the corner lattice; no eccentricity), and
    the seconds it took. Rows and columns follow OpenCV's order (``patternSize = (cols, rows)``)."""
    paths = list_images(folder)
    rows, cols = inner
    target = DotGrid(rows, cols, square_mm, 0.5 * square_mm)
    uv, status = [], []
    t0 = time.perf_counter()
    for p in paths:
        gray = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        ok, corners = cv2.findChessboardCornersSB(gray, (cols, rows))
        uv.append(corners.reshape(-1, 2).astype(float) if ok else np.full((rows * cols, 2), np.nan))
        status.append("found" if ok else "not found")
    size = gray.shape[::-1]
    return GridObservations(target, size, np.array(uv), status, [str(p) for p in paths]), \
        time.perf_counter() - t0


def opencv_same_model(obs: GridObservations, model: str, frames=None):
    """``cv2.calibrateCamera`` on the same observations with the camera model's parameters free
    (OPENCV: k3 fixed; RADIAL: square pixels, no tangential, k3 fixed), from OpenCV's own start."""
    frames = [j for j in range(obs.n_images) if np.all(np.isfinite(obs.uv[j]))] if frames is None else frames
    obj = [obs.target.points_in_obj().astype(np.float32) for _ in frames]
    img = [obs.uv[j].astype(np.float32) for j in frames]
    flags = cv2.CALIB_FIX_K3
    if model == "RADIAL":
        flags |= cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST
    K0 = cv2.initCameraMatrix2D(obj, img, obs.image_size)
    if model == "RADIAL":
        K0[0, 0] = K0[1, 1] = 0.5 * (K0[0, 0] + K0[1, 1])
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    t0 = time.perf_counter()
    rms, K, dist, *_ = cv2.calibrateCamera(obj, img, obs.image_size, K0, np.zeros(5), flags=flags)
    return {"K": K, "dist": dist.ravel(), "rms": rms, "time_s": time.perf_counter() - t0, "frames": frames}


def _halves_row(label, js):
    cv = js.get("cross_validation") or {}
    if cv.get("status") != "ok":
        return [label, cv.get("status", "–")] + ["–"] * 6
    worst = cv["worst"]
    focal = next(n for n in ("fx", "f", "f_px") if n in cv["params"])
    w = cv["params"][focal]
    return [label, fmt(cv["ratio"], 2), fmt(cv["p_value"], 2), f"{worst} ({cv['params'][worst]['z']:+.1f})",
            f"{w['diff']:+.2f}", f"{w['sigma_diff']:.2f}", f"{w['sigma']:.2f}", f"{w['sigma_from_halves']:.2f}"]


def models() -> None:
    """Camera models on real photos and on a flat grid turning on a table (the issue's checks)."""
    print(f"load: {' '.join(open('/proc/loadavg').read().split()[:3])}\n")
    halves = []
    if BOOFCV_CHESS.is_dir():
        obs, t_det = chessboard_observations(BOOFCV_CHESS)
        rows = []
        t0 = time.perf_counter()
        res = calibrate(obs, CalibrationOptions(motion="free", camera_model="OPENCV", correct_bias=False))
        t_ours = time.perf_counter() - t0
        js = res.to_json()
        s = js["sigma"]
        plain = calibrate(obs, CalibrationOptions(motion="free", camera_model="OPENCV", correct_bias=False,
                                                  reject_sigma=None, cross_validate=False)).to_json()
        cvr = opencv_same_model(obs, "OPENCV")
        K, d = cvr["K"], cvr["dist"]
        b = BOOFCV_CHESS_RESULT
        rows.append(["ours OPENCV", f"{js['frames_used']}/{obs.n_images}"]
                    + [f"{js[k]:.2f} ± {s[k]:.2f}" for k in ("fx", "fy", "cx", "cy")]
                    + [f"{js['dist'][0]:.3f}", f"{js['dist'][1]:.3f}", fmt(js["rms_px"], 3), js["rejected"],
                       f"{t_ours:.2f}"])
        rows.append(["ours OPENCV, no 3σ rejection", f"{plain['frames_used']}/{obs.n_images}"]
                    + [f"{plain[k]:.2f} ± {plain['sigma'][k]:.2f}" for k in ("fx", "fy", "cx", "cy")]
                    + [f"{plain['dist'][0]:.3f}", f"{plain['dist'][1]:.3f}", fmt(plain["rms_px"], 3), 0, "–"])
        rows.append(["OpenCV calibrateCamera (k3 fixed)", f"{len(cvr['frames'])}/{obs.n_images}",
                     f"{K[0, 0]:.2f}", f"{K[1, 1]:.2f}", f"{K[0, 2]:.2f}", f"{K[1, 2]:.2f}",
                     f"{d[0]:.3f}", f"{d[1]:.3f}", fmt(cvr["rms"], 3), "–", f"{cvr['time_s']:.2f}"])
        rows.append(["BoofCV (intrinsic.yaml)", "13/13", *(f"{b[k]:.2f}" for k in ("fx", "fy", "cx", "cy")),
                     "-0.256", "0.100", "–", "–", "–"])
        ours = np.array([js[k] for k in ("fx", "fy", "cx", "cy")])
        theirs = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
        print(f"### BoofCV chessboard (13 photos, 4x6 inner corners of 30 mm squares, "
              f"findChessboardCornersSB {t_det:.1f} s), hand-held, OPENCV model\n")
        print(table(["method", "frames", "fx", "fy", "cx", "cy", "k1", "k2", "RMS px", "rejected", "time s"], rows))
        plain_d = np.array([plain[k] for k in ("fx", "fy", "cx", "cy")]) - theirs
        print(f"\nours - OpenCV: fx fy cx cy {' '.join(f'{x:+.3f}' for x in ours - theirs)} px "
              f"(without rejection {' '.join(f'{x:+.4f}' for x in plain_d)}); "
              f"ours - BoofCV: {' '.join(f'{x:+.2f}' for x in ours - np.array(list(b.values())))} px; "
              f"time ours / OpenCV {t_ours / cvr['time_s']:.0f}x; warnings: {js['warnings'] or 'none'}\n")
        emit("models_chess", ours=ours, opencv=theirs, sigma=[s[k] for k in ("fx", "fy", "cx", "cy")],
             cross_validation=js["cross_validation"], model_error=js["model_error"])
        halves.append(_halves_row("chessboard, OPENCV", js))
    if BOOFCV.is_dir():
        target = DotGrid(8, 10, 25.0, 15.0)
        obs = observe_images(read_images(list_images(BOOFCV)), target)
        rows = []
        for label, opts in (("P1, pp, k1 k2 (as before)", dict(projection="pinhole", estimate_pp=True,
                                                                 distortion="k1k2")),
                            ("RADIAL", dict(camera_model="RADIAL")),
                            ("OPENCV", dict(camera_model="OPENCV"))):
            res = calibrate(obs, CalibrationOptions(motion="free", **opts))
            js = res.to_json()
            s = js["sigma"]
            rows.append([label, f"{js['frames_used']}/{obs.n_images}", f"{js['fx']:.2f} ± {s['f_px']:.2f}",
                         f"{js['fy']:.2f}", f"{js['cx']:.2f} ± {s['cx']:.2f}", f"{js['cy']:.2f} ± {s['cy']:.2f}",
                         fmt(js["rms_px"], 3), js["rejected"],
                         "; ".join(f"{e['term']} {100 * e['explained']:.0f} %" for e in js["model_error"]
                                   if e["significant"]) or "none"])
            halves.append(_halves_row(f"dots, {label}", js))
            emit("models_dots", label=label, calib={k: js[k] for k in ("fx", "fy", "cx", "cy", "dist", "rms_px")},
                 cross_validation=js["cross_validation"], model_error=js["model_error"])
        print("### BoofCV dot grid (6 photos), hand-held\n")
        print(table(["model", "frames", "fx", "fy", "cx", "cy", "RMS px", "rejected", "missing terms"], rows))
        print()
    print("### Cross-validation: the two halves of the frames (alternate frames) calibrated apart\n")
    print(table(["sequence, model", "ratio sqrt(chi2 / k)", "p", "worst (z)", "focal a - b px",
                 "predicted σ of a - b", "σ focal (all frames)", "|a - b| / 2"], halves))
    print()
    flat_turntable()


def flat_turntable() -> None:
    """A flat grid turning on a table, exact projections of a square-pixel OpenCV camera plus
    0.1 px noise: what OpenCV's default calibrateCamera returns against ours with OPENCV."""
    rng = np.random.default_rng(0)
    K = np.array([[520.0, 0, 330.0], [0, 520.0, 239.5], [0, 0, 1]])  # cy at the image centre
    dist = np.array([-0.25, 0.08, 0.0, 0.0, 0.0])
    target = DotGrid(7, 9, 30.0, 15.0)
    from reconstruct.geometry.model import look_at
    R_ct, t_ct = look_at([0.0, -400.0, 350.0])
    uv = []
    for j in range(24):
        R = R_ct @ rz(np.radians(4.0 * j))
        x, _ = cv2.projectPoints(target.points_in_obj(), cv2.Rodrigues(R)[0], t_ct, K, dist)
        uv.append(x[:, 0] + 0.1 * rng.normal(size=x[:, 0].shape))
    obs = GridObservations(target, (640, 480), np.array(uv), ["found"] * 24)
    res = calibrate(obs, CalibrationOptions(motion="turntable", camera_model="OPENCV", correct_bias=False))
    js = res.to_json()
    cvr = opencv_same_model(obs, "OPENCV")
    Kc = cvr["K"]
    rows = [["truth", "520", "520", "330", "239.5", "–", "–"],
            ["ours OPENCV", f"{js['fx']:.2f} ± {js['sigma']['fx']:.2f}", f"{js['fy']:.2f}",
             f"{js['cx']:.2f} ± {js['sigma']['cx']:.2f}", f"{js['cy']:.2f}", fmt(js["rms_px"], 3),
             ", ".join(js["unobservable"])],
            ["OpenCV calibrateCamera (k3 fixed)", f"{Kc[0, 0]:.2f}", f"{Kc[1, 1]:.2f}", f"{Kc[0, 2]:.2f}",
             f"{Kc[1, 2]:.2f}", fmt(cvr["rms"], 3), "(none flagged)"]]
    print("### Flat 7x9 grid turning on a table (24 frames over 92 degrees, 0.1 px noise, simulated)\n")
    print(table(["method", "fx", "fy", "cx", "cy", "RMS px", "unobservable"], rows))
    emit("models_flat_turntable", ours=[js[k] for k in ("fx", "fy", "cx", "cy")],
         opencv=[Kc[0, 0], Kc[1, 1], Kc[0, 2], Kc[1, 2]], unobservable=js["unobservable"])


def _timed(fn, *args, **kwargs):
    t0 = time.process_time()
    out = fn(*args, **kwargs)
    return out, time.process_time() - t0


def _ours_whole_image(images, target, reference_uv=None):
    """(n_images, n_dots, 2) our labelled centres, each image searched whole (no tracking), and
    the CPU seconds of detection + labelling per image; ``reference_uv`` (the truth) only chooses
    among the grid's symmetric labellings, as for OpenCV's."""
    uv, seconds = np.full((len(images), target.n_dots, 2), np.nan), []
    for j, im in enumerate(images):
        t0 = time.process_time()
        dots = detect_dots(im, (2.0, 40.0))
        labels = label_grid(dots.centres_uv, target, areas_px=dots.areas_px,
                            reference_uv=None if reference_uv is None else reference_uv[j])
        seconds.append(time.process_time() - t0)
        if labels.found:
            uv[j] = labels.uv
    return uv, np.array(seconds)


def speed(frames: int = 8) -> None:
    """Per-frame CPU time of our dot pipeline against cv2.findCirclesGrid on the same frames, and
    both centre errors (rendered frames: against the simulator's ellipse centres, which both
    detectors measure; the eccentricity correction is the solve's, under a millisecond a frame)."""
    rows = []
    sets = []
    for name, rig in RIGS.items():
        sim, _ = render(rig, frames=frames, seed=1000, step_deg=90.0 / frames)
        sets.append((name, sim.images, TARGET, truth_uv(sim.truth, "centroids_px")))
    if BOOFCV.is_dir():
        sets.append(("BoofCV photos", read_images(list_images(BOOFCV)), DotGrid(8, 10, 25.0, 15.0), None))
    for name, images, target, truth in sets:
        gray = [im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in images]
        uv, t_ours = _ours_whole_image(gray, target, truth)
        obs, t_track = _timed(observe_images, images, target,
                              motion="turntable" if truth is not None else "free")
        cv_rows = []
        for tuned in (False, True):
            uv_cv, t_cv = _timed(opencv_detect, gray, target, tuned, uv if truth is None else truth)
            cv_rows.append((tuned, uv_cv, t_cv / len(images)))
        t_cv_default = cv_rows[0][2]
        for label, uv_m, found, t in (
                ("ours, whole image", uv, np.isfinite(uv[:, 0, 0]).sum(), float(np.mean(t_ours))),
                ("ours, tracked (observe_images)", obs.uv, len(obs.frames_found()), t_track / len(images)),
                *((("OpenCV tuned blobs" if tuned else "OpenCV default"), u, np.isfinite(u[:, 0, 0]).sum(), t)
                  for tuned, u, t in cv_rows)):
            err = centre_error_px(uv_m, truth) if truth is not None else (np.nan, np.nan)
            agree = np.nan
            if truth is None and not label.startswith("ours"):
                both = np.isfinite(uv_m[..., 0]) & np.isfinite(uv[..., 0])
                agree = float(np.median(np.linalg.norm(uv_m[both] - uv[both], axis=1))) if both.any() else np.nan
            rows.append([name, label, f"{found}/{len(images)}", fmt(err[0], 3), fmt(agree, 3),
                         f"{t:.3f}", f"{t / t_cv_default:.1f}"])
            emit("speed", set=name, method=label, found=int(found), centre_rms_px=err[0], seconds_per_frame=t)
    print("### Dot pipeline against cv2.findCirclesGrid, CPU seconds per frame (time.process_time)\n")
    print(table(["frames", "method", "found", "centre err RMS px", "median to ours px", "CPU s / frame",
                 "ratio to OpenCV default"], rows))


def main(argv=None) -> int:
    global EMIT_JSON
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("section", choices=("accuracy", "convergence", "efficiency", "boofcv", "centres",
                                        "models", "speed", "all"))
    ap.add_argument("--draws", type=int, default=100, help="track draws per rig (efficiency)")
    ap.add_argument("--image-draws", type=int, default=50, help="rendered draws per rig (efficiency)")
    ap.add_argument("--image-frames", type=int, default=8, help="frames per rendered draw (efficiency)")
    ap.add_argument("--image-supersample", type=int, default=4,
                    help="renderer samples per pixel along each axis (efficiency, centres; the preset's is 4)")
    ap.add_argument("--rig", choices=tuple(RIGS), action="append", help="only this rig (efficiency; repeatable)")
    ap.add_argument("--image-size", type=lambda t: tuple(int(x) for x in t.split("x")), default=None,
                    help="WxH of the rendered frames, principal point at the centre (efficiency; default the preset's)")
    ap.add_argument("--sheet-margin", type=float, default=None,
                    help="sheet beyond the outer dots' centres, mm (efficiency; the preset's is 9.5)")
    ap.add_argument("--json", action="store_true", help="also print one JSON line per measurement on stderr")
    args = ap.parse_args(argv)
    EMIT_JSON = args.json
    sections = ("accuracy", "convergence", "efficiency", "boofcv", "models") if args.section == "all" \
        else (args.section,)
    for s in sections:
        if s == "efficiency":
            efficiency(args.draws, args.image_draws, args.image_frames, args.image_supersample,
                       tuple(args.rig or RIGS), args.image_size, args.sheet_margin)
        elif s == "centres":
            centres(args.image_draws, args.image_supersample)
        else:
            globals()[s]()
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
