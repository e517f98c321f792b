"""The calibration report: a pure function from a calibration result to a report folder."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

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
        detections and reprojections.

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

    obs_rms = rms_px(obs.residual_px[obs.used])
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
    if frame is None:
        notes.append("No frame image was given, so there is no detection overlay.")
    report = {"generator": GENERATOR, "kind": "calibration", "title": "Turntable camera calibration",
              "status": calib.get("status"), "message": calib.get("message"),
              "usable": calib.get("usable"), "notes": notes,
              "table": parameter_rows(calib, CALIBRATION_ROWS, truth)}

    def build(tmp: Path) -> list:
        entries: list = []

        def add(fig_and_data, fig_id, title, caption):
            entries.append(plots.write_figure(tmp, fig_and_data, fig_id, title, caption))

        add(plots.convergence_figure(history), "calib_convergence",
              "Convergence",
              "Cost (½ Σ |r|²), RMS reprojection error and the parameter traces against "
              "Levenberg–Marquardt iteration (cf. figure 6a of Szeliski & Kang); dashed lines start "
              "a robust round or solve.")
        rms, count = per_frame_rms_px(obs, n_frames)
        add(plots.per_frame_rms_figure(rms, count, obs_rms), "calib_frame_rms",
              "RMS residual per frame",
              f"sqrt(mean |predicted − observed|²) over the observations in use of each frame; "
              f"dashed: all frames ({obs_rms:.4g} px).")
        add(plots.residual_vectors_figure(obs, image_size), "calib_residual_vectors",
              "Residual vectors over the image",
              "predicted − observed at each observation, magnified (factor in the title) and "
              "coloured by length; rejected observations as red crosses.")
        add(plots.residual_histogram_figure(obs), "calib_residual_histogram",
              "Residual histogram",
              "u and v components of the residuals in use, with the normal density of the same RMS; "
              "heavy tails or a shifted centre show up against it.")
        add(plots.angles_figure(angles_deg, truth_angles, sigma_angles), "calib_angles",
              "Turntable angles",
              "recovered turntable angle per frame" + (
                  "; right: recovered − true, after removing the common offset the gauge leaves "
                  "free (cf. figure 6b)." if truth_angles is not None else "."))
        if frame is not None:
            add(plots.frame_overlay_figure(image, obs, frame[1]), "calib_overlay",
                  f"Frame {frame[1]}: detections and reprojections",
                  f"{frame[0].name}: detected dot centres (green circles), reprojections of the "
                  "estimate (red +), joined by yellow lines, zoomed onto the detections; pixel centres at "
                  "integer (u, v).")
        return entries

    inputs = [frame[0]] if frame is not None else []
    return write_report_dir(out_dir, report, build, inputs)
