"""Summaries the figures show: functions of a result's residuals and angles, never an estimate."""

from __future__ import annotations

import numpy as np

from reconstruct.output.report.contract import Observations, SegmentObservations


def rms_px(residual_px: np.ndarray) -> float:
    """Radial RMS ``sqrt(mean_k |e_k|^2)`` of (N, 2) residuals in pixels; NaN when N = 0.

    The same definition as the engine's ``rms_px`` with identity whitening.
    """
    if len(residual_px) == 0:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum(residual_px ** 2, axis=1))))


#: relative disagreement between a result's rms_px and the observations' RMS worth a note (both are
#: sqrt(mean |e|^2) over the used observations, so a consistent result agrees to rounding).
RMS_MISMATCH = 0.01


def rms_mismatch_note(reported_rms_px, observed_rms_px: float) -> str | None:
    """A note when the result's ``rms_px`` disagrees with the RMS of the observations handed to the
    report (a sign that the observations or the predictions are not those of the result)."""
    if reported_rms_px is None or not np.isfinite(observed_rms_px):
        return None
    reported = float(reported_rms_px)
    if np.isfinite(reported) and abs(observed_rms_px - reported) <= RMS_MISMATCH * observed_rms_px:
        return None
    return (f"rms_px of the result ({reported:.4g} px) differs from the RMS of the observations "
            f"given to the report ({observed_rms_px:.4g} px).")


def image_rms_px(obs: Observations, segments: SegmentObservations | None = None) -> float:
    """RMS image error over the observations in use, one term per observation: ``|e|`` for a point,
    the perpendicular distance from its observed line for a segment endpoint (the along-line slide
    is nearly free, eq. 14). Without segments this is :func:`rms_px` of the points."""
    sq = np.sum(obs.residual_px[obs.used] ** 2, axis=1)
    if segments is not None:
        sq = np.r_[sq, segments.perpendicular_px[segments.used] ** 2]
    return float(np.sqrt(np.mean(sq))) if sq.size else float("nan")


def per_frame_rms_px(obs: Observations, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """RMS residual of every frame over the observations in use.

    Parameters
    ----------
    obs : Observations
    n_frames : int, number of frames (at least ``obs.frame.max() + 1``).

    Returns
    -------
    rms : (n_frames,) pixels, NaN for a frame without used observations.
    count : (n_frames,) int, used observations per frame.
    """
    used = obs.used
    return frame_rms(obs.frame[used], np.sum(obs.residual_px[used] ** 2, axis=1), n_frames)


def frame_rms(frame: np.ndarray, squared: np.ndarray, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """``sqrt(mean squared)`` per frame: ``frame (K,)`` int indices, ``squared (K,)`` squared errors.

    Returns
    -------
    rms : (n_frames,), NaN for a frame without entries; count : (n_frames,) int.
    """
    count = np.bincount(frame, minlength=n_frames)[:n_frames]
    total = np.bincount(frame, weights=squared, minlength=n_frames)[:n_frames]
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(count > 0, np.sqrt(total / np.maximum(count, 1)), np.nan)
    return rms, count


def wrap_deg(angle_deg: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-180, 180) degrees."""
    return (np.asarray(angle_deg, float) + 180.0) % 360.0 - 180.0


def angle_errors_deg(estimate_deg: np.ndarray, truth_deg: np.ndarray) -> dict:
    """Recovered minus true turntable angles, gauge-invariantly.

    The turntable angles are defined up to a common offset (turning the table frame about its axis
    changes every ``theta_j`` by the same amount and ``R_cam_table`` to compensate), so the errors are
    shown after removing their circular mean.

    Parameters
    ----------
    estimate_deg, truth_deg : (n,) degrees, NaN where a frame was skipped.

    Returns
    -------
    dict with ``error_deg (n,)`` (wrapped, offset removed, NaN where either is missing),
    ``offset_deg`` (the removed common offset), ``rms_deg`` (RMS of ``error_deg``) and ``n`` (frames
    compared).
    """
    est = np.asarray(estimate_deg, float)
    tru = np.asarray(truth_deg, float)
    if est.shape != tru.shape:
        raise ValueError(f"recovered and true angles must have the same shape, got {est.shape} and "
                         f"{tru.shape}")
    both = np.isfinite(est) & np.isfinite(tru)
    error = np.full(est.shape, np.nan)
    if not np.any(both):
        return {"error_deg": error, "offset_deg": float("nan"), "rms_deg": float("nan"), "n": 0}
    raw = np.radians(wrap_deg(est[both] - tru[both]))
    offset = float(np.degrees(np.arctan2(np.mean(np.sin(raw)), np.mean(np.cos(raw)))))
    error[both] = wrap_deg(np.degrees(raw) - offset)
    return {"error_deg": error, "offset_deg": offset,
            "rms_deg": float(np.sqrt(np.mean(error[both] ** 2))), "n": int(np.sum(both))}


def arrow_scale(residual_px: np.ndarray, image_width_px: float) -> float:
    """Magnification of residual arrows so the 95th-percentile arrow spans 4 % of the image width.

    Returns 1 when there are no nonzero residuals.
    """
    if len(residual_px) == 0:
        return 1.0
    size = float(np.percentile(np.linalg.norm(residual_px, axis=1), 95))
    if not np.isfinite(size) or size <= 0:
        return 1.0
    raw = 0.04 * image_width_px / size
    # round to 1, 2 or 5 times a power of ten so the caption states a readable factor
    exponent = np.floor(np.log10(raw))
    mantissa = raw / 10 ** exponent
    nice = 1.0 if mantissa < 2 else 2.0 if mantissa < 5 else 5.0
    return float(nice * 10 ** exponent)
