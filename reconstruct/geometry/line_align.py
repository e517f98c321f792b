"""3D error of recovered segments (the paper's figure 13a): the best similarity or projective transform of an
estimate onto true points and true (infinite) lines."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from reconstruct.geometry.align import align_projective, align_similarity, apply_homogeneous


def point_to_line_3d(points: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Components ``(n, 3)`` of ``points (n, 3)`` off the infinite lines through ``ends (n, 2, 3)``
    (the vector from the line to the point, perpendicular to it)."""
    a, b = ends[:, 0], ends[:, 1]
    d = b - a
    d = d / np.linalg.norm(d, axis=1)[:, None]
    v = points - a
    return v - np.einsum("nk,nk->n", v, d)[:, None] * d


@dataclass
class LineAlignment:
    """The best transform of an estimate onto true points and true lines.

    Attributes
    ----------
    kind : {"similarity", "projective"}
    matrix : (4, 4) homogeneous transform from estimate to truth.
    rms_lines : float, RMS 3D distance of the aligned endpoints to their true lines (NaN without
        segments).
    rms_points : float, RMS 3D distance of the aligned points to the true points (NaN without points).
    aligned_points, aligned_ends : (n, 3) and (S, 2, 3), the estimate after the transform.
    """

    kind: str
    matrix: np.ndarray
    rms_lines: float
    rms_points: float
    aligned_points: np.ndarray
    aligned_ends: np.ndarray


def _similarity_matrix(x: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.exp(x[3]) * Rotation.from_rotvec(x[:3]).as_matrix()
    T[:3, 3] = x[4:7]
    return T


def align_to_lines(est_ends, true_ends, est_points=None, true_points=None,
                   kind: str = "similarity") -> LineAlignment:
    """Best similarity or 3D projective transform from the estimate to the truth.

    Minimises the 3D distances of the transformed endpoints to the true (infinite) lines plus, when
    given, of the transformed points to the true points; starts from the endpoint-to-endpoint fit of
    :mod:`reconstruct.geometry.align`.

    Parameters
    ----------
    est_ends, true_ends : (S, 2, 3) estimated and true segment endpoints (S may be 0).
    est_points, true_points : (n, 3) or None, estimated and true points in corresponding order.
    kind : {"similarity", "projective"}
    """
    if kind not in ("similarity", "projective"):
        raise ValueError(f"kind must be 'similarity' or 'projective', got {kind!r}")
    E, L = np.asarray(est_ends, float).reshape(-1, 2, 3), np.asarray(true_ends, float).reshape(-1, 2, 3)
    X = np.zeros((0, 3)) if est_points is None else np.asarray(est_points, float).reshape(-1, 3)
    Y = np.zeros((0, 3)) if true_points is None else np.asarray(true_points, float).reshape(-1, 3)
    if E.shape != L.shape or X.shape != Y.shape:
        raise ValueError(f"estimate and truth must match: ends {E.shape} vs {L.shape}, points "
                         f"{X.shape} vs {Y.shape}")
    allX, allY = np.vstack([X, E.reshape(-1, 3)]), np.vstack([Y, L.reshape(-1, 3)])
    if len(allX) < (3 if kind == "similarity" else 5):
        raise ValueError(f"need at least {3 if kind == 'similarity' else 5} points and endpoints "
                         f"to align, got {len(allX)}")
    line_of = np.repeat(L, 2, axis=0)     # (2S, 2, 3): the true line of every endpoint

    def transform(x, P):
        T = _similarity_matrix(x) if kind == "similarity" else x.reshape(4, 4)
        return apply_homogeneous(T, P)

    def residual(x):
        return np.r_[(transform(x, X) - Y).ravel(),
                     point_to_line_3d(transform(x, E.reshape(-1, 3)), line_of).ravel()]

    if kind == "similarity":
        T0 = align_similarity(allX, allY).matrix
        s = np.cbrt(np.linalg.det(T0[:3, :3]))
        x0 = np.r_[Rotation.from_matrix(T0[:3, :3] / s).as_rotvec(), np.log(s), T0[:3, 3]]
    else:
        x0 = align_projective(allX, allY).matrix.ravel()
    sol = least_squares(residual, x0, method="lm", x_scale="jac")
    T = _similarity_matrix(sol.x) if kind == "similarity" else sol.x.reshape(4, 4) / np.linalg.norm(sol.x)
    Xa = apply_homogeneous(T, X)
    Ea = apply_homogeneous(T, E.reshape(-1, 3))
    d_lines = point_to_line_3d(Ea, line_of)
    rms = lambda r: float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))) if len(r) else float("nan")
    return LineAlignment(kind, T, rms(d_lines), rms(Xa - Y), Xa, Ea.reshape(-1, 2, 3))
