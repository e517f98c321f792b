"""The parameter table: values with their standard deviations and, where given, the truth."""

from __future__ import annotations

import math
from numbers import Real

import numpy as np

#: (key, unit) of the rows shown first, in this order, when the result has them.
#: Calibration lengths are in the unit of the target's pitch, millimetres (calib.target).
CALIBRATION_ROWS = (
    ("projection", ""), ("model", ""), ("motion", ""), ("f_px", "px"), ("fx", "px"), ("fy", "px"),
    ("s", "px"), ("eta", "1/mm"), ("cx", "px"), ("cy", "px"), ("dist", ""), ("image_size", "px"), ("tilt_deg", "deg"),
    ("distance", "mm"), ("R_cam_table", ""), ("t", "mm"), ("c", "mm"), ("rms_px", "px"),
    ("frames_used", ""), ("iterations", ""),
)
SCAN_ROWS = (
    ("mode", ""), ("projection", ""), ("motion", ""), ("f_px", "px"), ("s", "px"),
    ("eta", "1/unit"), ("cx", "px"), ("cy", "px"), ("pp", "px"), ("k", ""), ("tilt_deg", "deg"),
    ("distance", "unit"), ("R_cam_table", ""), ("q_cam_table", ""), ("t", "unit"),
    ("t_cam_table", "unit"), ("c", "unit"), ("rms_px", "px"), ("median_error_px", "px"),
    ("n_frames", ""), ("n_points", ""), ("iterations", ""),
)
#: keys never shown as table rows (they have figures of their own or are not parameters).
NOT_ROWS = {"status", "angles_deg", "history", "points", "observations", "sigma", "truth", "K", "message",
            "usable", "segments", "camera_centres_in_obj"}
#: truth values derived from the truth's camera matrix, and other names the truth may use.
TRUTH_ALIASES = {"t": ("t", "t_cam_table"), "t_cam_table": ("t_cam_table", "t"), "f_px": ("f_px",),
                 "cx": ("cx",), "cy": ("cy",)}


def _is_numeric_list(value, max_len: int = 9) -> bool:
    arr = np.asarray(value, dtype=object)
    flat = arr.reshape(-1)
    return 0 < flat.size <= max_len and all(isinstance(v, Real) and not isinstance(v, bool)
                                            for v in flat)


def truth_value(truth: dict | None, key: str):
    """The truth's value of parameter ``key``, or None (``f_px``, ``cx``, ``cy`` from its ``K``)."""
    if not truth:
        return None
    for alias in TRUTH_ALIASES.get(key, (key,)):
        if alias in truth:
            return truth[alias]
    K = truth.get("K")
    if K is not None and key in ("f_px", "cx", "cy"):
        K = np.asarray(K, float)
        return float({"f_px": K[0, 0], "cx": K[0, 2], "cy": K[1, 2]}[key])
    return None


def parameter_rows(result: dict, ordered_rows, truth: dict | None = None) -> list[dict]:
    """Rows ``{name, unit, value, sigma, truth}`` for every parameter the result has.

    The rows of ``ordered_rows`` come first; any other top-level number or short numeric list
    follows, then one row per entry of a top-level dict of numbers (``err3d.similarity``), so a
    pipeline's extra quantities show up without changing the report.
    """
    sigma = result.get("sigma") or {}
    if not isinstance(sigma, dict):
        raise ValueError(f"sigma must be a dict name -> standard deviation, got {type(sigma).__name__}")
    known = [k for k, _ in ordered_rows]
    units = dict(ordered_rows)
    extra = [k for k, v in result.items()
             if k not in known and k not in NOT_ROWS
             and (isinstance(v, Real) and not isinstance(v, bool) or _is_numeric_list(v))]
    rows = []
    for key in known + extra:
        if key not in result or result[key] is None:
            continue
        rows.append({"name": key, "unit": units.get(key, ""), "value": result[key],
                     "sigma": sigma.get(key), "truth": truth_value(truth, key)})
    for key, value in result.items():  # a dict of numbers (e.g. err3d) gives a row per entry
        if key not in NOT_ROWS and isinstance(value, dict) and value and all(
                isinstance(v, Real) and not isinstance(v, bool) for v in value.values()):
            rows += [{"name": f"{key}.{k}", "unit": "", "value": v, "sigma": None, "truth": None}
                     for k, v in value.items()]
    return rows


def _decimals_for(sigma: float) -> int:
    """Decimal places that show ``sigma`` to two significant digits."""
    return max(0, 1 - int(math.floor(math.log10(sigma))))


def format_number(value, sigma=None) -> str:
    """``value ± sigma`` with the value rounded where the standard deviation's second digit is;
    ``value (fixed)`` when ``sigma`` is 0; the value to 6 digits without a standard deviation."""
    if value is None:
        return "—"
    if isinstance(value, bool) or not isinstance(value, Real):
        return str(value)
    value = float(value)
    if not math.isfinite(value):
        return str(value)
    if isinstance(sigma, Real) and math.isfinite(sigma) and sigma > 0:
        d = _decimals_for(float(sigma))
        return f"{value:.{d}f} ± {float(sigma):.{d}f}"
    text = str(int(value)) if value == int(value) and abs(value) < 1e15 else f"{value:.6g}"
    # a standard deviation of exactly zero is how a result marks a parameter held fixed
    return f"{text} (fixed)" if isinstance(sigma, Real) and sigma == 0 else text


def format_cell(value, sigma=None) -> str:
    """Format a scalar, a list (element-wise with a matching list of sigmas) or a string."""
    if isinstance(value, (list, tuple, np.ndarray)):
        arr = np.asarray(value, dtype=object)
        if arr.ndim == 2:
            sig = np.asarray(sigma, dtype=object) if sigma is not None else None
            return "[" + "; ".join(
                format_cell(list(row), list(sig[i]) if sig is not None and sig.shape == arr.shape
                            else None) for i, row in enumerate(arr)) + "]"
        sig = list(sigma) if isinstance(sigma, (list, tuple, np.ndarray)) and \
            len(sigma) == len(value) else [None] * len(value)
        return "[" + ", ".join(format_number(v, s) for v, s in zip(value, sig)) + "]"
    return format_number(value, sigma)
