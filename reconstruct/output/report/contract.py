"""The input contract of the reports: plain dicts and arrays that mirror the JSON outputs.

Everything here checks and normalises what a pipeline hands to a report; nothing estimates anything.
The contract is documented in ``docs/reports.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real
from pathlib import Path

import numpy as np

#: history keys that are bookkeeping, not traces to plot.
HISTORY_META_KEYS = ("iteration", "round", "pass", "stage", "track_round", "accepted")
#: history keys whose change marks the start of a new solve (a robust round, a calibration pass,
#: a stage of the incremental scan, a round of the scan's track rejection).
HISTORY_BREAK_KEYS = ("round", "pass", "stage", "track_round")


@dataclass(frozen=True)
class Observations:
    """Image observations of one result, flat arrays.

    Attributes
    ----------
    frame : (N,) int, frame index of each observation.
    point : (N,) int, point (calibration) or track (scan) index of each observation.
    uv_observed : (N, 2) float, measured pixel position ``(u, v)``.
    uv_predicted : (N, 2) float, reprojection of the final estimate; non-finite where the model
        could not predict the observation (e.g. behind the camera).
    rejected : (N,) bool, rejected by the robust pass.
    """

    frame: np.ndarray
    point: np.ndarray
    uv_observed: np.ndarray
    uv_predicted: np.ndarray
    rejected: np.ndarray

    @property
    def residual_px(self) -> np.ndarray:
        """``uv_predicted - uv_observed``, (N, 2) pixels."""
        return self.uv_predicted - self.uv_observed

    @property
    def used(self) -> np.ndarray:
        """(N,) bool: not rejected and predictable, the observations residual statistics use."""
        return ~self.rejected & np.all(np.isfinite(self.uv_predicted), axis=1)


def _int_array(values, name: str, what: str = "observations") -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise ValueError(f"{what}[{name!r}] must have shape (N,), got {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not (np.issubdtype(arr.dtype, np.floating) and np.all(arr == np.round(arr))):
            raise ValueError(f"{what}[{name!r}] must hold integers, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    if np.any(arr < 0):
        raise ValueError(f"{what}[{name!r}] must be non-negative indices")
    return arr


def parse_observations(observations) -> Observations:
    """Check and normalise the ``observations`` mapping.

    Parameters
    ----------
    observations : mapping with ``frame (N,)``, ``point (N,)``, ``uv_observed (N, 2)``,
        ``uv_predicted (N, 2)`` and ``rejected (N,)`` (array-likes).

    Raises
    ------
    ValueError
        A key is missing, a shape disagrees, or ``uv_observed`` is not finite.
    """
    if not hasattr(observations, "keys"):
        raise ValueError(f"observations must be a mapping, got {type(observations).__name__}")
    needed = ("frame", "point", "uv_observed", "uv_predicted", "rejected")
    missing = [k for k in needed if k not in observations]
    if missing:
        raise ValueError(f"observations is missing {missing}; expected keys {list(needed)}")
    frame = _int_array(observations["frame"], "frame")
    point = _int_array(observations["point"], "point")
    n = frame.shape[0]
    uv_obs = np.asarray(observations["uv_observed"], float)
    uv_pred = np.asarray(observations["uv_predicted"], float)
    rejected = np.asarray(observations["rejected"])
    for name, arr, shape in (("point", point, (n,)), ("uv_observed", uv_obs, (n, 2)),
                             ("uv_predicted", uv_pred, (n, 2)), ("rejected", rejected, (n,))):
        if arr.shape != shape:
            raise ValueError(f"observations[{name!r}] must have shape {shape} to match frame (N={n}), "
                             f"got {arr.shape}")
    if rejected.size and rejected.dtype != bool:
        if not np.all(np.isin(rejected, (0, 1))):
            raise ValueError("observations['rejected'] must hold booleans")
    if not np.all(np.isfinite(uv_obs)):
        raise ValueError("observations['uv_observed'] must be finite")
    return Observations(frame, point, uv_obs, uv_pred, rejected.astype(bool))


@dataclass(frozen=True)
class SegmentObservations:
    """Observed line segments of one result and their reprojections, one row per segment seen in a
    frame.

    Attributes
    ----------
    frame : (M,) int, frame index.
    segment : (M,) int, segment id.
    observed : (M, 2, 2) float, the observed endpoints ``(u, v)`` in pixels.
    predicted : (M, 2, 2) float, the reprojected endpoints of the estimate (non-finite where none).
    rejected : (M, 2) bool, each endpoint observation rejected by the robust pass.
    """

    frame: np.ndarray
    segment: np.ndarray
    observed: np.ndarray
    predicted: np.ndarray
    rejected: np.ndarray

    @property
    def perpendicular_px(self) -> np.ndarray:
        """``(M, 2)`` signed distance (pixels) of each reprojected endpoint from its observed line,
        the paper's image error for lines (section 8.3)."""
        d = self.observed[:, 1] - self.observed[:, 0]
        n = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.linalg.norm(d, axis=1)[:, None]
        return np.einsum("mk,mek->me", n, self.predicted - self.observed[:, :1])

    @property
    def used(self) -> np.ndarray:
        """(M, 2) bool: endpoint observations not rejected and predictable."""
        return ~self.rejected & np.all(np.isfinite(self.predicted), axis=2)


def parse_segment_observations(segment_observations) -> SegmentObservations:
    """Check and normalise the ``segment_observations`` mapping.

    Parameters
    ----------
    segment_observations : mapping with ``frame (M,)``, ``segment (M,)``, ``observed (M, 2, 2)``,
        ``predicted (M, 2, 2)`` and ``rejected (M, 2)`` (array-likes;
        ``reconstruct.scan.lines.LineResult.segment_observations()``).

    Raises
    ------
    ValueError
        A key is missing, a shape disagrees, ``observed`` is not finite or an observed segment has
        zero length.
    """
    if not hasattr(segment_observations, "keys"):
        raise ValueError(f"segment_observations must be a mapping, got "
                         f"{type(segment_observations).__name__}")
    needed = ("frame", "segment", "observed", "predicted", "rejected")
    missing = [k for k in needed if k not in segment_observations]
    if missing:
        raise ValueError(f"segment_observations is missing {missing}; expected keys {list(needed)}")
    frame = _int_array(segment_observations["frame"], "frame", "segment_observations")
    segment = _int_array(segment_observations["segment"], "segment", "segment_observations")
    m = frame.shape[0]
    observed = np.asarray(segment_observations["observed"], float)
    predicted = np.asarray(segment_observations["predicted"], float)
    rejected = np.asarray(segment_observations["rejected"])
    for name, arr, shape in (("segment", segment, (m,)), ("observed", observed, (m, 2, 2)),
                             ("predicted", predicted, (m, 2, 2)), ("rejected", rejected, (m, 2))):
        if arr.shape != shape:
            raise ValueError(f"segment_observations[{name!r}] must have shape {shape} to match frame "
                             f"(M={m}), got {arr.shape}")
    if rejected.size and rejected.dtype != bool and not np.all(np.isin(rejected, (0, 1))):
        raise ValueError("segment_observations['rejected'] must hold booleans")
    if not np.all(np.isfinite(observed)):
        raise ValueError("segment_observations['observed'] must be finite")
    if np.any(np.linalg.norm(observed[:, 1] - observed[:, 0], axis=1) == 0):
        raise ValueError("segment_observations['observed'] has a zero-length segment (no normal)")
    return SegmentObservations(frame, segment, observed, predicted, rejected.astype(bool))


def require_keys(result, needed, what: str) -> None:
    """Raise ``ValueError`` naming the keys of ``needed`` that the mapping ``result`` lacks."""
    if not hasattr(result, "keys"):
        raise ValueError(f"{what} must be a mapping, got {type(result).__name__}")
    missing = [k for k in needed if k not in result]
    if missing:
        raise ValueError(f"{what} is missing {missing}")


def angles_array(values, name: str) -> np.ndarray:
    """A list of angles in degrees with ``None`` where skipped, as a float array with NaN, (n,)."""
    if not isinstance(values, (list, tuple, np.ndarray)):
        raise ValueError(f"{name} must be a list of degrees (null where skipped), got "
                         f"{type(values).__name__}")
    out = np.array([np.nan if v is None else v for v in values], dtype=float).reshape(-1)
    if np.any(np.isinf(out)):
        raise ValueError(f"{name} must be finite or null")
    return out


def angle_sigmas_deg(result: dict, n_frames: int) -> np.ndarray | None:
    """``result['sigma']['angles_deg']`` as an (n_frames,) array with NaN where null, or None when
    the result has no per-frame angle standard deviations."""
    sigma = result.get("sigma")
    if not isinstance(sigma, dict) or sigma.get("angles_deg") is None:
        return None
    out = angles_array(sigma["angles_deg"], "sigma['angles_deg']")
    if out.shape != (n_frames,):
        raise ValueError(f"sigma['angles_deg'] must have one entry per frame ({n_frames}), got "
                         f"{out.size}")
    return out


def parse_history(history, what: str) -> list[dict]:
    """Check a per-iteration history: a list of dicts, each with ``iteration``, ``cost`` and ``rms_px``."""
    if not isinstance(history, (list, tuple)):
        raise ValueError(f"{what}['history'] must be a list of dicts, got {type(history).__name__}")
    for i, entry in enumerate(history):
        if not isinstance(entry, dict):
            raise ValueError(f"{what}['history'][{i}] must be a dict, got {type(entry).__name__}")
        missing = [k for k in ("iteration", "cost", "rms_px") if k not in entry]
        if missing:
            raise ValueError(f"{what}['history'][{i}] is missing {missing}")
    return list(history)


def history_traces(history: list[dict]) -> dict[str, np.ndarray]:
    """Every numeric scalar trace of a history (bookkeeping keys and booleans left out).

    Returns
    -------
    dict name -> (n_iterations,) float array, NaN where an entry lacks the key; ``"iteration"`` first.
    """
    names: list[str] = []
    for entry in history:
        for key, value in entry.items():
            if key not in names and key not in HISTORY_META_KEYS and isinstance(value, Real) \
                    and not isinstance(value, bool):
                names.append(key)
    return {key: np.array([float(e[key]) if isinstance(e.get(key), Real) else np.nan
                           for e in history]) for key in ["iteration"] + names}


def history_breaks(history: list[dict]) -> list[float]:
    """Iterations at which a new robust round or solve starts (a ``HISTORY_BREAK_KEYS`` value
    changes from one entry to the next)."""
    starts = []
    for before, entry in zip(history, history[1:]):
        if any(before.get(k) != entry.get(k) for k in HISTORY_BREAK_KEYS):
            starts.append(float(entry["iteration"]))
    return starts


def parse_frame_image(frame_image) -> tuple[Path, int] | None:
    """``{"path": str, "frame": int}`` -> ``(Path, frame)``, or None when not given."""
    if frame_image is None:
        return None
    require_keys(frame_image, ("path", "frame"), "frame_image")
    path = Path(frame_image["path"])
    frame = frame_image["frame"]
    if not isinstance(frame, (int, np.integer)) or isinstance(frame, bool) or frame < 0:
        raise ValueError(f"frame_image['frame'] must be a non-negative int, got {frame!r}")
    if not path.is_file():
        raise ValueError(f"frame_image['path'] must name an existing image file, got {str(path)!r}")
    return path, int(frame)


def as_points(values, name: str) -> np.ndarray:
    """A finite (n, 3) float array."""
    arr = np.asarray(values, float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def finite_or_none(x):
    """JSON-safe copy: numpy to Python, NaN/inf to None, recursively."""
    if isinstance(x, dict):
        return {str(k): finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_or_none(v) for v in x]
    if isinstance(x, np.ndarray):
        return finite_or_none(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x
