"""The calibration report's own figures and tables: every image (a row and an overlay thumbnail),
the coverage of the image by the target, the views of a hand-held target, and the solver's
internals split from what a user reads.

Each ``*_figure`` returns ``(Figure, data)`` as in :mod:`reconstruct.output.report.plots`.
"""

from __future__ import annotations

import cv2
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from reconstruct.output.report.contract import HISTORY_META_KEYS, Observations
from reconstruct.output.report.plots import image_extent, new_figure
from reconstruct.output.report.stats import rms_px

#: history traces of the solver's workings, shown last (after what a user reads)
INTERNAL_TRACES = ("cost", "mu", "step_norm")
#: traces that mean nothing without a turntable (free motion: each frame has its own pose)
TURNTABLE_TRACES = ("tilt_deg", "distance")

#: The coverage warning (a rule of thumb, as mrcal's and OpenCV's guides give it, not a measured
#: threshold): distortion grows towards the corners and the principal point trades with the pose
#: unless the target is seen across the image, so warn when all frames' target outlines together
#: cover less than this fraction of the image ...
MIN_COVERED_FRACTION = 0.25
#: ... or no detection reaches further from the image centre than this fraction of the way to a corner.
MIN_REACH_FRACTION = 0.5


def split_history(history: list[dict], motion: str) -> tuple[list[dict], list[dict]]:
    """``(user, internal)``: the history with the solver internals (``INTERNAL_TRACES``) taken out,
    and with only them; free motion also drops the turntable traces, which stay at their start."""
    hidden = set(INTERNAL_TRACES) | (set(TURNTABLE_TRACES) if motion == "free" else set())
    user = [{k: v for k, v in e.items() if k not in hidden} for e in history]
    internal = [{k: v for k, v in e.items() if k in HISTORY_META_KEYS or k in INTERNAL_TRACES}
                for e in history]
    return user, internal


def frame_rows(obs: Observations, n_frames: int, n_dots: int, status, names) -> list[dict]:
    """One row per image: ``frame``, ``image``, ``status``, ``dots`` (found, of ``n_dots``),
    ``rejected``, ``rms_px`` (over the observations in use; NaN without any)."""
    rows = []
    for j in range(n_frames):
        sel = obs.frame == j
        used = sel & obs.used
        rows.append({"frame": j, "image": names[j] if names else "",
                     "status": status[j] if status else "",
                     "dots": f"{int(np.sum(sel))} of {n_dots}", "rejected": int(np.sum(sel & obs.rejected)),
                     "rms_px": rms_px(obs.residual_px[used])})
    return rows


def coverage(obs: Observations, image_size, n_frames: int) -> dict:
    """How much of the image the target covers over all frames.

    Returns
    -------
    dict: ``covered_fraction`` (area of the union of every frame's convex hull of detections over the
    image area), ``reach_fraction`` (largest distance of a detection from the image centre over the
    centre-to-corner distance), ``span_px`` ``[width, height]`` of the box around all detections, and
    ``hulls`` (per frame the hull's vertices, (k, 2) lists; empty where fewer than 3 detections).
    """
    W, H = image_size
    step = 4  # image pixels per mask cell: the union's area to a few per cent, at 1/16 of the cost
    mask = np.zeros((int(np.ceil(H / step)), int(np.ceil(W / step))), np.uint8)
    hulls = []
    for j in range(n_frames):
        uv = obs.uv_observed[obs.frame == j]
        if len(uv) < 3:
            hulls.append([])
            continue
        hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)
        hulls.append(hull.tolist())
        # pixel u spans [u - 0.5, u + 0.5]: mask cell i spans [i step - 0.5, (i + 1) step - 0.5]
        cv2.fillConvexPoly(mask, np.round((hull + 0.5) / step - 0.5).astype(np.int32), 1)
    centre = np.array([(W - 1) / 2, (H - 1) / 2])
    uv = obs.uv_observed
    reach = float(np.max(np.linalg.norm(uv - centre, axis=1)) / np.hypot(W / 2, H / 2)) if len(uv) else 0.0
    span = (uv.max(0) - uv.min(0)).tolist() if len(uv) else [0.0, 0.0]
    return {"covered_fraction": float(mask.mean()), "reach_fraction": reach, "span_px": span,
            "hulls": hulls}


def coverage_notes(cov: dict, image_size, estimated: list[str]) -> list[str]:
    """Warnings when the target covers too little of the image (``MIN_COVERED_FRACTION``,
    ``MIN_REACH_FRACTION``); ``estimated`` names what the calibration estimated beyond f and pose
    (e.g. ``["distortion", "principal point"]``)."""
    W, H = image_size
    small = cov["covered_fraction"] < MIN_COVERED_FRACTION
    near = cov["reach_fraction"] < MIN_REACH_FRACTION
    if not (small or near):
        return []
    seen = (f"the target covers little of the image — {100 * cov['covered_fraction']:.0f} % of {W} × {H} px "
            f"over all frames (its detections span {cov['span_px'][0]:.0f} × {cov['span_px'][1]:.0f} px and "
            f"reach {100 * cov['reach_fraction']:.0f} % of the way to the corners)")
    if estimated:
        what = " and ".join(estimated)
        verb = "is" if len(estimated) == 1 else "are"
        effect = f"too little to fix {what}: {what} {verb} extrapolated outside the seen area"
    else:
        effect = ("too little to estimate distortion or the principal point (both are held fixed here; "
                  "a lens with distortion would bias f and the pose)")
    return [f"Warning: {seen}, {effect}. Take more frames with the target near the edges and corners "
            "(see the coverage map)."]


def coverage_figure(obs: Observations, image_size, cov: dict) -> tuple[Figure, dict]:
    """The image frame with every frame's target outline (convex hull of its detections), the
    detections in use (dots) and the rejected ones (red crosses)."""
    W, H = image_size
    fig = new_figure(8, 8 * H / W * 0.85 + 0.7)
    ax = fig.subplots()
    hulls = [np.asarray(h) for h in cov["hulls"] if len(h)]
    for hull in hulls:
        ax.fill(hull[:, 0], hull[:, 1], color="tab:blue", alpha=0.12, lw=0)
        ax.plot(*np.vstack([hull, hull[:1]]).T, color="tab:blue", lw=0.6)
    ax.plot(obs.uv_observed[obs.used, 0], obs.uv_observed[obs.used, 1], ".", color="k", ms=2)
    if np.any(obs.rejected):
        ax.plot(obs.uv_observed[obs.rejected, 0], obs.uv_observed[obs.rejected, 1], "x", color="red", ms=5,
                label="rejected")
        ax.legend(fontsize=8, loc="upper right")
    ax.add_patch(Rectangle((-0.5, -0.5), W, H, fill=False, ec="k", lw=1.2))
    left, right, bottom, top = image_extent(image_size)
    ax.set(xlim=(left - 0.02 * W, right + 0.02 * W), ylim=(bottom + 0.02 * H, top - 0.02 * H),
           xlabel="u [px]", ylabel="v [px]")
    ax.set_aspect("equal")
    ax.set_title(f"target outlines of {len(hulls)} frames: {100 * cov['covered_fraction']:.0f} % of the image "
                 f"covered, {100 * cov['reach_fraction']:.0f} % of the way to the corners reached", fontsize=10)
    return fig, {k: cov[k] for k in ("covered_fraction", "reach_fraction", "span_px")}


def thumbnail_view(obs: Observations, image_size, margin: float = 0.15) -> tuple[float, float, float, float]:
    """``(u0, u1, v0, v1)``: the box around every frame's detections with ``margin`` of its size on each
    side, within the image; one view for all thumbnails, so the target's motion shows from one to
    the next, and a small target is not lost in a whole frame."""
    W, H = image_size
    if len(obs.uv_observed) == 0:
        return -0.5, W - 0.5, -0.5, H - 0.5
    lo, hi = obs.uv_observed.min(0), obs.uv_observed.max(0)
    pad = margin * (hi - lo) + 10.0
    return (max(lo[0] - pad[0], -0.5), min(hi[0] + pad[0], W - 0.5),
            max(lo[1] - pad[1], -0.5), min(hi[1] + pad[1], H - 0.5))


def thumbnail_figure(image: np.ndarray, obs: Observations, frame: int, title: str,
                     view=None) -> tuple[Figure, dict]:
    """A small overlay of one image: detections in use (green circles), their reprojections (red +),
    rejected detections (magenta x) joined to their reprojections (magenta lines); ``view``
    ``(u0, u1, v0, v1)`` (default the whole image)."""
    H, W = image.shape[:2]
    u0, u1, v0, v1 = view if view is not None else (-0.5, W - 0.5, -0.5, H - 0.5)
    fig = new_figure(3.6, 3.6 * (v1 - v0) / (u1 - u0) + 0.35)
    ax = fig.subplots()
    ax.imshow(image, cmap="gray" if image.ndim == 2 else None, extent=image_extent((W, H)),
              interpolation="antialiased")
    sel = obs.frame == frame
    used, rej = sel & obs.used, sel & obs.rejected
    o, p = obs.uv_observed, obs.uv_predicted
    ax.plot(o[used, 0], o[used, 1], "o", mfc="none", mec="lime", ms=3, mew=0.6)
    ax.plot(p[used, 0], p[used, 1], "+", color="red", ms=3, mew=0.6)
    if np.any(rej):
        ax.add_collection(LineCollection(np.stack([o[rej], p[rej]], axis=1), colors="magenta", linewidths=0.8))
        ax.plot(o[rej, 0], o[rej, 1], "x", color="magenta", ms=5, mew=1.0)
    ax.set_xlim(u0, u1)
    ax.set_ylim(v1, v0)
    ax.set_axis_off()
    rms = rms_px(obs.residual_px[used])
    ax.set_title(title, fontsize=8)
    return fig, {"frame": frame, "n_detections": int(np.sum(sel)), "n_rejected": int(np.sum(rej)),
                 "rms_px": rms, "view_px": [float(u0), float(u1), float(v0), float(v1)]}


def views_figure(rvecs, tvecs, frames) -> tuple[Figure, dict]:
    """A hand-held target's views: per frame, the angle between the camera's optical axis and the
    target's normal (0 = seen face-on) and the distance from the camera to the target's centre.

    Parameters
    ----------
    rvecs, tvecs : (n, 3) Rodrigues vectors and translations of each used frame's pose
        (``p_in_cam = R p_in_obj + t``), millimetres.
    frames : (n,) image index of each pose.
    """
    R = [cv2.Rodrigues(np.asarray(r, float))[0] for r in rvecs]
    normal_in_cam = np.array([r[:, 2] for r in R])            # object z in camera coordinates
    tilt_deg = np.degrees(np.arccos(np.clip(np.abs(normal_in_cam[:, 2]), 0.0, 1.0)))
    distance = np.linalg.norm(np.asarray(tvecs, float), axis=1)
    fig = new_figure(10, 3.2)
    axes = fig.subplots(1, 2)
    axes[0].plot(frames, tilt_deg, "o-", ms=4)
    axes[0].set(xlabel="frame", ylabel="view angle [deg]", ylim=(0, max(60.0, tilt_deg.max() + 5)))
    axes[0].set_title("angle between optical axis and target normal", fontsize=10)
    axes[1].plot(frames, distance, "o-", ms=4, color="tab:green")
    axes[1].set(xlabel="frame", ylabel="distance [mm]")
    axes[1].set_title("camera to target centre", fontsize=10)
    for ax in axes:
        ax.grid(alpha=0.3)
    return fig, {"frame": list(frames), "view_angle_deg": tilt_deg, "distance_mm": distance}
