"""The calibration report: a pure function from a calibration result to a report folder."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from reconstruct.output.report import calibration_figures as figures
from reconstruct.output.report import plots
from reconstruct.output.report.contract import (angle_sigmas_deg, angles_array, parse_frame_image,
                                         parse_history, parse_observations, require_keys)
from reconstruct.output.report.page import GENERATOR, write_report_dir
from reconstruct.output.report.stats import per_frame_rms_px, rms_mismatch_note, rms_px
from reconstruct.output.report.table import CALIBRATION_ROWS, parameter_rows

#: keys a calibration result must have (the rest of calib.json is shown when present).
CALIBRATION_KEYS = ("projection", "cx", "cy", "image_size", "tilt_deg", "distance", "angles_deg",
                    "rms_px", "frames_used", "iterations", "history")
def image_size_of(result: dict, what: str) -> tuple[int, int]:
    """``result['image_size']`` as ``(W, H)`` positive ints."""
    size = result["image_size"]
    if (not isinstance(size, (list, tuple, np.ndarray)) or len(size) != 2
            or not all(float(v) == int(v) and int(v) > 0 for v in size)):
        raise ValueError(f"{what}['image_size'] must be [W, H] positive integers, got {size!r}")
    return int(size[0]), int(size[1])


def load_rgb(path: Path, image_size) -> np.ndarray:
    """Read an image as (H, W) grey or (H, W, 3) RGB uint8 and check it is ``image_size`` (W, H)."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"frame_image['path'] {str(path)!r} is not an image OpenCV can read")
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB
        image = cv2.cvtColor(image, code)
    W, H = image_size
    if image.shape[:2] != (H, W):
        raise ValueError(f"frame_image {str(path)!r} is {image.shape[1]}x{image.shape[0]} pixels, "
                         f"expected image_size {W}x{H}")
    return image


def write_calibration_report(out_dir, calib: dict, observations, truth: dict | None = None,
                             frame_image: dict | None = None) -> Path:
    """Write ``report.html``, ``report.json`` and the PNGs of a calibration into ``out_dir``.

    Parameters
    ----------
    out_dir : path of the report folder; created, or replaced if it holds an earlier report.
    calib : the ``calib.json`` dict (keys in docs/reports.md; at least ``CALIBRATION_KEYS`` and
        either ``f_px`` or ``s`` and ``eta``).
    observations : mapping of ``frame (N,)``, ``point (N,)``, ``uv_observed (N, 2)``,
        ``uv_predicted (N, 2)``, ``rejected (N,)``.
    truth : the simulator's truth.json dict (``angles_deg``, ``K``, ``tilt_deg``, ``distance``, ...),
        optional.
    frame_image : ``{"path": image file, "frame": index}``, optional; overlays that frame's
        detections and reprojections, zoomed onto the grid. Every image named by
        ``calib['image_paths']`` (when all are readable) also gets an overlay thumbnail.

    Returns
    -------
    Path of ``report.html``.

    Raises
    ------
    ValueError
        The inputs break the contract, or ``out_dir`` exists and is not a report folder.
    """
    require_keys(calib, CALIBRATION_KEYS, "calib")
    if "f_px" not in calib and not ("s" in calib and "eta" in calib):
        raise ValueError("calib must have f_px (projection P1) or s and eta (projection P2)")
    image_size = image_size_of(calib, "calib")
    angles_deg = angles_array(calib["angles_deg"], "calib['angles_deg']")
    history = parse_history(calib["history"], "calib")
    obs = parse_observations(observations)
    n_frames = len(angles_deg)
    if obs.frame.size and obs.frame.max() >= n_frames:
        raise ValueError(f"observations['frame'] goes up to {obs.frame.max()} but calib['angles_deg'] "
                         f"has {n_frames} frames")
    truth_angles = None
    if truth is not None:
        if not isinstance(truth, dict):
            raise ValueError(f"truth must be a dict, got {type(truth).__name__}")
        if "angles_deg" in truth:
            truth_angles = angles_array(truth["angles_deg"], "truth['angles_deg']")
            if truth_angles.shape != angles_deg.shape:
                raise ValueError(f"truth['angles_deg'] has {truth_angles.size} frames, calib "
                                 f"['angles_deg'] {angles_deg.size}")
    sigma_angles = angle_sigmas_deg(calib, n_frames)
    frame = parse_frame_image(frame_image)
    image = load_rgb(frame[0], image_size) if frame is not None else None
    if frame is not None and frame[1] >= n_frames:
        raise ValueError(f"frame_image['frame'] = {frame[1]} but there are {n_frames} frames")
    hand_held = calib.get("motion") == "free"
    paths = image_paths(calib, n_frames)

    obs_rms = rms_px(obs.residual_px[obs.used])
    cov = figures.coverage(obs, image_size, n_frames)
    notes = [n for n in [rms_mismatch_note(calib["rms_px"], obs_rms)] if n]
    notes += [f"Warning: {w}." for w in calib.get("warnings") or []]
    if calib.get("unobservable"):
        notes.append(f"Not determined by these images, held: {', '.join(calib['unobservable'])} "
                     "(fy: tied to fx).")
    cv = calib.get("cross_validation") or {}
    if cv.get("status") == "ok" and cv.get("ratio") is not None:
        notes.append(f"Cross-validation (alternate frames calibrated apart): the halves' camera "
                     f"parameters differ by {cv['ratio']:.2g}× their predicted σ (χ² "
                     f"{cv['chi2']:.3g} for {len(cv['params'])}, p = {cv['p_value']:.2g}; worst "
                     f"{cv['worst']}).")
    if hand_held:
        notes.append("Hand-held calibration (motion free): every image has its own pose of the target, "
                     "so there are no turntable angles; tilt_deg, distance, R_cam_table and t are the "
                     "pose of the first image used.")
    notes += figures.coverage_notes(cov, image_size, estimated_beyond_f(calib))
    if frame is None and not paths:
        notes.append("No image was given, so there are no detection overlays.")
    grid = calib.get("grid") or {}
    n_dots = int(grid.get("rows", 0)) * int(grid.get("cols", 0)) or int(np.max(obs.point, initial=-1)) + 1
    rows = figures.frame_rows(obs, n_frames, n_dots, calib.get("frame_status"),
                              [p.name for p in paths] if paths else None)
    report = {"generator": GENERATOR, "kind": "calibration",
              "title": "Hand-held camera calibration" if hand_held else "Turntable camera calibration",
              "status": calib.get("status"), "message": calib.get("message"),
              "usable": calib.get("usable"), "notes": notes,
              "table": parameter_rows(calib, CALIBRATION_ROWS, truth),
              "tables": [{"id": "calib_images", "title": "Images",
                          "caption": "Every image: how the grid labelling went (found, relabelled, or why it "
                                     "was skipped), the dots found of the grid's, those the 3-sigma pass "
                                     "rejected, and the RMS residual of the rest.",
                          "columns": ["frame", "image", "status", "dots found", "rejected", "RMS [px]"],
                          "rows": [[r["frame"], r["image"], r["status"], r["dots"], r["rejected"], r["rms_px"]]
                                   for r in rows]}]}
    user_history, solver_history = figures.split_history(history, calib.get("motion", "turntable"))

    def build(tmp: Path) -> list:
        entries: list = []

        def add(fig_and_data, fig_id, title, caption):
            entries.append(plots.write_figure(tmp, fig_and_data, fig_id, title, caption))

        add(figures.coverage_figure(obs, image_size, cov), "calib_coverage", "Coverage of the image",
            "The outline of the target (convex hull of its detections) in every image, over the image "
            "frame; dots: detections in use, red crosses: rejected ones. Distortion and the principal "
            "point are fixed only where the target was seen.")
        if hand_held:
            add(figures.views_figure(calib["rvecs"], calib["tvecs"], used_frames(obs, n_frames)),
                "calib_views", "Views of the target",
                "Each image's pose of the target: the angle between the optical axis and the target's "
                "normal (views of 0° alone leave f and the distance entangled) and the distance (mm).")
        else:
            add(plots.angles_figure(angles_deg, truth_angles, sigma_angles), "calib_angles",
                "Turntable angles",
                "recovered turntable angle per frame (red crosses mark skipped frames)" + (
                    "; right: recovered − true, after removing the common offset the gauge leaves "
                    "free (cf. figure 6b)." if truth_angles is not None else "."))
        rms, count = per_frame_rms_px(obs, n_frames)
        add(plots.per_frame_rms_figure(rms, count, obs_rms), "calib_frame_rms",
            "RMS residual per frame",
            f"sqrt(mean |predicted − observed|²) over the observations in use of each frame; "
            f"dashed: all frames ({obs_rms:.4g} px).")
        add(plots.residual_vectors_figure(obs, image_size), "calib_residual_vectors",
            "Residual vectors over the image",
            "predicted − observed at each observation, magnified (factor in the title) and "
            "coloured by length; rejected observations as red crosses where they were detected.")
        add(plots.residual_histogram_figure(obs), "calib_residual_histogram",
            "Residual histogram",
            "u and v components of the residuals in use, with the normal density of the same RMS; "
            "heavy tails or a shifted centre show up against it.")
        if frame is not None:
            add(plots.frame_overlay_figure(image, obs, frame[1]), "calib_overlay",
                f"Frame {frame[1]}: detections and reprojections",
                f"{frame[0].name}: detected dot centres (green circles), reprojections of the "
                "estimate (red +), joined by yellow lines; rejected detections (magenta x) joined to "
                "their reprojections (magenta lines); zoomed onto the detections; pixel centres at "
                "integer (u, v).")
        if paths:
            entries.append(thumbnails(tmp, paths, obs, image_size, rows))
        add(plots.convergence_figure(user_history), "calib_convergence",
            "Convergence",
            "RMS reprojection error and the parameter traces against Levenberg–Marquardt iteration "
            "(cf. figure 6a of Szeliski & Kang); dashed lines start a robust round or solve.")
        add(plots.convergence_figure(solver_history), "calib_solver",
            "Solver internals",
            "Cost (½ Σ |r|²), the damping μ and the step norm per iteration: how the solver went, "
            "for whoever debugs it.")
        return entries

    inputs = ([frame[0]] if frame is not None else []) + paths
    return write_report_dir(out_dir, report, build, inputs)


def image_paths(calib: dict, n_frames: int) -> list[Path]:
    """``calib['image_paths']`` as Paths when it names one readable file per frame, else ``[]``
    (an image moved since the calibration only costs the thumbnails)."""
    names = calib.get("image_paths")
    if not isinstance(names, list) or len(names) != n_frames:
        return []
    paths = [Path(str(n)) for n in names]
    return paths if all(p.is_file() for p in paths) else []


def estimated_beyond_f(calib: dict) -> list[str]:
    """What the calibration estimated that needs the target seen across the image."""
    sigma = calib.get("sigma") or {}
    out = []
    if any(v for v in np.ravel(np.asarray(sigma.get("dist") or [0.0], dtype=float)) if np.isfinite(v)):
        out.append("distortion")
    if (sigma.get("cx") or 0.0) > 0:
        out.append("the principal point")
    return out


def used_frames(obs, n_frames: int) -> np.ndarray:
    """The frames with observations, in order (the poses of a free-motion calibration)."""
    return np.flatnonzero(np.bincount(obs.frame, minlength=n_frames) > 0)


def thumbnails(tmp: Path, paths: list[Path], obs, image_size, rows: list[dict]) -> dict:
    """The gallery entry of every image's overlay thumbnail (``calib_thumb_<frame>.png``)."""
    items = []
    view = figures.thumbnail_view(obs, image_size)
    for j, path in enumerate(paths):
        r = rows[j]
        rms = "" if not np.isfinite(r["rms_px"]) else f", RMS {r['rms_px']:.2g} px"
        caption = f"{j}: {path.name}, {r['status']}, {r['dots']} dots{rms}"
        fig_and_data = figures.thumbnail_figure(load_rgb(path, image_size), obs, j, f"frame {j}: {r['status']}",
                                                view)
        entry = plots.write_figure(tmp, fig_and_data, f"calib_thumb_{j:03d}", caption, caption)
        items.append({"file": entry["file"], "caption": caption, "data": entry["data"]})
    return {"id": "calib_thumbnails", "title": "Every image",
            "caption": "Detections in use (green circles) and their reprojections (red +); rejected "
                       "detections (magenta x) joined to their reprojections; every thumbnail shows the "
                       "same part of the image, the box around all detections. Click one to see it at "
                       "its own size.",
            "items": items}
