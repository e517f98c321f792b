"""Synthetic tracks from true projections: noise, dropouts, gross outliers; CSV writers.

``tracks.csv``: header ``frame,track,u,v``, one row per observation, sorted by frame then track;
``segments.csv``: header ``frame,segment,u1,v1,u2,v2``. Pixels as in docs/conventions.md.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import numpy as np

VISIBILITY = ("normal", "all")


@dataclass
class TrackOptions:
    """How observed tracks deviate from the truth.

    Attributes
    ----------
    noise_px : std of the isotropic Gaussian noise added to every coordinate, pixels.
    dropout : probability that an otherwise visible observation is missing.
    outliers : fraction of the kept observations replaced by gross outliers: the true position
        moved by 10 to 50 px in a random direction (kept inside the image).
    visibility : "normal" (a surface point is seen where its normal faces the camera) or "all"
        (every point is seen, as in the paper's synthetic tests). Grids and segments ignore it.
    slide_fraction : segments only: each endpoint slides along its segment by a uniform fraction
        in ``[-slide_fraction, slide_fraction]`` of the projected length (line trackers do not know
        endpoints), before noise.
    """

    noise_px: float = 0.0
    dropout: float = 0.0
    outliers: float = 0.0
    visibility: str = "normal"
    slide_fraction: float = 0.0

    def __post_init__(self):
        if not self.noise_px >= 0:
            raise ValueError(f"track noise must be >= 0 px, got {self.noise_px}")
        for name in ("dropout", "outliers"):
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(f"{name} must lie in [0, 1), got {getattr(self, name)}")
        if self.visibility not in VISIBILITY:
            raise ValueError(f"visibility must be one of {VISIBILITY}, got {self.visibility!r}")
        if not 0 <= self.slide_fraction <= 0.5:
            raise ValueError(f"slide_fraction must lie in [0, 0.5], got {self.slide_fraction}")

    def to_dict(self) -> dict:
        return {"noise_px": float(self.noise_px), "dropout": float(self.dropout),
                "outliers": float(self.outliers), "visibility": self.visibility,
                "slide_fraction": float(self.slide_fraction)}


def _outlier_offsets(uv: np.ndarray, image_size, rng: np.random.Generator) -> np.ndarray:
    """Gross-outlier positions ``(k, 2)``: each of ``uv`` ``(k, 2)`` moved 10-50 px in a random
    direction, redrawn until inside the image (a tracker only reports positions in the image)."""
    W, H = image_size
    out = uv.copy()
    todo = np.ones(len(uv), bool)
    for _ in range(1000):
        if not todo.any():
            return out
        k = int(todo.sum())
        phi = rng.uniform(0, 2 * np.pi, k)
        r = rng.uniform(10.0, 50.0, k)
        cand = uv[todo] + np.column_stack([r * np.cos(phi), r * np.sin(phi)])
        ok = (cand[:, 0] >= 0) & (cand[:, 0] <= W - 1) & (cand[:, 1] >= 0) & (cand[:, 1] <= H - 1)
        idx = np.flatnonzero(todo)
        out[idx[ok]] = cand[ok]
        todo[idx[ok]] = False
    if todo.any():
        raise ValueError(f"cannot place gross outliers 10-50 px from the truth inside a {W}x{H} "
                         "image: use a larger image or no outliers")
    return out


def make_tracks(centres_px: np.ndarray, seen: np.ndarray, opts: TrackOptions, image_size,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Observed point tracks.

    Parameters
    ----------
    centres_px : (F, n, 2) true projections, pixels.
    seen : (F, n) bool, which points are visible in which frame.

    Returns
    -------
    rows : (N, 4) float ``frame, track, u, v`` sorted by frame then track.
    outlier : (N,) bool, rows that are gross outliers.
    """
    F, n = seen.shape
    jj, ii = np.nonzero(seen)
    keep = rng.uniform(size=len(jj)) >= opts.dropout
    jj, ii = jj[keep], ii[keep]
    uv = centres_px[jj, ii] + rng.normal(0.0, 1.0, (len(jj), 2)) * opts.noise_px
    outlier = rng.uniform(size=len(jj)) < opts.outliers
    uv[outlier] = _outlier_offsets(centres_px[jj[outlier], ii[outlier]], image_size, rng)
    rows = np.column_stack([jj, ii, uv]).astype(float)
    return rows.reshape(-1, 4), outlier


def still_tracks(n_frames: int, count: int, first_id: int, opts: TrackOptions, image_size,
                 missing, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Tracks of ``count`` still background features (a table edge, cloth, a cable): fixed image
    positions, uniform at least 10 px inside the image, that do not turn with the table.

    Each is seen in every frame not in ``missing``, with ``opts.dropout`` and ``opts.noise_px``
    (no gross outliers). Track ids are ``first_id .. first_id + count - 1``.

    Returns
    -------
    rows : (N, 4) float ``frame, track, u, v`` sorted by frame then track.
    positions_px : (count, 2) the true image positions.
    """
    W, H = image_size
    pos = np.column_stack([rng.uniform(10.0, W - 11.0, count), rng.uniform(10.0, H - 11.0, count)])
    seen = np.ones((n_frames, count), bool)
    seen[list(missing)] = False
    jj, ii = np.nonzero(seen)
    keep = rng.uniform(size=len(jj)) >= opts.dropout
    jj, ii = jj[keep], ii[keep]
    uv = pos[ii] + rng.normal(0.0, 1.0, (len(jj), 2)) * opts.noise_px
    return np.column_stack([jj, ii + first_id, uv]).astype(float).reshape(-1, 4), pos


def make_segment_tracks(ends_px: np.ndarray, seen: np.ndarray, opts: TrackOptions, image_size,
                        rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Observed segment tracks.

    Parameters
    ----------
    ends_px : (F, m, 4) true endpoint projections ``u1, v1, u2, v2``.
    seen : (F, m) bool.

    Returns
    -------
    rows : (M, 6) float ``frame, segment, u1, v1, u2, v2``.
    outlier : (M,) bool: rows whose whole segment was moved by a gross offset.
    """
    jj, ss = np.nonzero(seen)
    keep = rng.uniform(size=len(jj)) >= opts.dropout
    jj, ss = jj[keep], ss[keep]
    e = ends_px[jj, ss].copy()
    a, b = e[:, 0:2], e[:, 2:4]
    d = b - a
    sl = rng.uniform(-opts.slide_fraction, opts.slide_fraction, (len(jj), 2))
    a2 = a + sl[:, :1] * d
    b2 = b + sl[:, 1:] * d
    e = np.column_stack([a2, b2]) + rng.normal(0.0, 1.0, (len(jj), 4)) * opts.noise_px
    outlier = rng.uniform(size=len(jj)) < opts.outliers
    if outlier.any():
        mid = (e[outlier, 0:2] + e[outlier, 2:4]) / 2
        shift = _outlier_offsets(mid, image_size, rng) - mid
        e[outlier] += np.tile(shift, 2)
    rows = np.column_stack([jj, ss, e]).astype(float)
    return rows.reshape(-1, 6), outlier


def atomic_bytes(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder renamed into place;
    the file gets the ordinary mode of a new file (``0666`` less the umask, not mkstemp's 0600)."""
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp_", dir=d)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_csv_atomic(path: str, header: str, rows: np.ndarray, n_int: int = 2) -> None:
    """Write ``rows`` under ``header``: the first ``n_int`` columns as integers, the rest with
    6 decimals; through :func:`atomic_bytes`."""
    lines = [header] + [",".join([str(int(v)) for v in r[:n_int]] + [f"{v:.6f}" for v in r[n_int:]])
                        for r in rows]
    atomic_bytes(path, ("\n".join(lines) + "\n").encode())


def read_tracks_csv(path: str) -> np.ndarray:
    """Read ``tracks.csv`` (or ``segments.csv``) written by :func:`write_csv_atomic` into a float
    array ``(N, columns)``."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return data
