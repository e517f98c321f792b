"""Alignment of a reconstructed point set to the truth, for gauge-invariant error measures.

Structure from motion recovers points up to a similarity (calibrated camera), an affine or a projective
transform (the paper's figure 9a). These functions find the best such transform from estimate to truth
in the least-squares sense and report the RMS 3D distance that remains.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares


@dataclass
class Alignment:
    """The best transform from estimated to true points.

    Attributes
    ----------
    kind : {"similarity", "affine", "projective"}
    matrix : (4, 4) homogeneous transform taking estimate to truth.
    aligned : (n, 3) the estimated points after the transform.
    rms : float, RMS 3D distance between ``aligned`` and the truth, in the truth's units.
    """

    kind: str
    matrix: np.ndarray
    aligned: np.ndarray
    rms: float


def _check_pair(estimate, truth, minimum):
    X = np.asarray(estimate, float)
    Y = np.asarray(truth, float)
    if X.ndim != 2 or X.shape[1] != 3 or X.shape != Y.shape:
        raise ValueError(f"estimate and truth must both have shape (n, 3), got {X.shape} and {Y.shape}")
    if X.shape[0] < minimum:
        raise ValueError(f"need at least {minimum} points to align, got {X.shape[0]}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise ValueError("estimate and truth must be finite")
    return X, Y


def _rms(A, B) -> float:
    return float(np.sqrt(np.mean(np.sum((A - B) ** 2, axis=1))))


def apply_homogeneous(matrix, points) -> np.ndarray:
    """Apply a (4, 4) transform to (n, 3) points, dividing by the last coordinate."""
    Xh = np.c_[points, np.ones(len(points))] @ np.asarray(matrix, float).T
    return Xh[:, :3] / Xh[:, 3:4]


def align_similarity(estimate, truth, allow_reflection: bool = False) -> Alignment:
    """Best ``s R x + t`` in least squares (Umeyama 1991).

    Parameters
    ----------
    estimate, truth : (n, 3) arrays, n >= 3, in corresponding order.
    allow_reflection : bool
        If true, ``R`` may be improper (det -1): orthographic reconstructions are unique only up to a
        mirror image (the Necker reversal). Default: a proper rotation.
    """
    X, Y = _check_pair(estimate, truth, 3)
    mx, my = X.mean(0), Y.mean(0)
    Xc, Yc = X - mx, Y - my
    U, S, Vt = np.linalg.svd(Yc.T @ Xc / len(X))
    D = np.eye(3)
    if not allow_reflection:
        D[2, 2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = U @ D @ Vt
    var_x = np.mean(np.sum(Xc ** 2, axis=1))
    s = float(np.trace(np.diag(S) @ D) / var_x) if var_x > 0 else 1.0
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = my - s * R @ mx
    aligned = X @ (s * R).T + T[:3, 3]
    return Alignment("similarity", T, aligned, _rms(aligned, Y))


def align_affine(estimate, truth) -> Alignment:
    """Best ``A x + t`` in least squares; n >= 4 points not all coplanar."""
    X, Y = _check_pair(estimate, truth, 4)
    Xh = np.c_[X, np.ones(len(X))]
    M, *_ = np.linalg.lstsq(Xh, Y, rcond=None)
    T = np.eye(4)
    T[:3, :] = M.T
    aligned = Xh @ M
    return Alignment("affine", T, aligned, _rms(aligned, Y))


def align_projective(estimate, truth) -> Alignment:
    """Best 3D homography in the sense of 3D distance after division (n >= 5 points).

    Hartley-normalised linear estimate, then refined by minimising the 3D residuals with
    ``scipy.optimize.least_squares``. The affine fit is the starting point when it is better.
    """
    X, Y = _check_pair(estimate, truth, 5)

    def normaliser(P):
        m = P.mean(0)
        d = np.mean(np.linalg.norm(P - m, axis=1)) or 1.0
        N = np.eye(4)
        N[:3, :3] *= np.sqrt(3) / d
        N[:3, 3] = -m * np.sqrt(3) / d
        return N

    Nx, Ny = normaliser(X), normaliser(Y)
    Xn = apply_homogeneous(Nx, X)
    Yn = apply_homogeneous(Ny, Y)
    # DLT: Y_k ~ H X_k gives 3 equations per point: (h_r . X) - y_r (h_4 . X) = 0.
    Xh = np.c_[Xn, np.ones(len(Xn))]
    rows = []
    for r in range(3):
        block = np.zeros((len(Xn), 16))
        block[:, 4 * r:4 * r + 4] = Xh
        block[:, 12:16] = -Yn[:, r:r + 1] * Xh
        rows.append(block)
    _, _, Vt = np.linalg.svd(np.vstack(rows))
    H_lin = Vt[-1].reshape(4, 4)

    def residual(h):
        Hh = h.reshape(4, 4)
        den = Xh @ Hh[3]
        return ((Xh @ Hh[:3].T) / den[:, None] - Yn).ravel()

    H_aff = align_affine(Xn, Yn).matrix
    starts = [H_lin / np.linalg.norm(H_lin), H_aff / np.linalg.norm(H_aff)]
    best = None
    for H0 in starts:
        if np.any(np.abs(Xh @ H0[3]) < 1e-12):
            continue
        sol = least_squares(residual, H0.ravel(), method="lm", x_scale="jac")
        if best is None or sol.cost < best.cost:
            best = sol
    Hn = best.x.reshape(4, 4)
    T = np.linalg.inv(Ny) @ Hn @ Nx
    T /= np.linalg.norm(T)
    aligned = apply_homogeneous(T, X)
    return Alignment("projective", T, aligned, _rms(aligned, Y))


def alignment_errors(estimate, truth) -> dict:
    """RMS 3D error after the best similarity, affine and projective transform (figure 9a)."""
    X, Y = _check_pair(estimate, truth, 5)
    return {"similarity": align_similarity(X, Y).rms,
            "affine": align_affine(X, Y).rms,
            "projective": align_projective(X, Y).rms}
