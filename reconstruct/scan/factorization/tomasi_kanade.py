"""Tomasi--Kanade (1992) factorisation of point tracks seen by orthographic cameras.

Model (orthographic or weak-perspective camera ``f``)::

    uv[f, p] = s_f * R_f[:2] @ X[p] + t_f                (s_f = 1 for orthographic)

Steps: centre each view's points on their centroid (which removes ``t_f``), take the best rank-3
approximation ``W ~ M S`` of the ``2F x P`` measurement matrix by SVD (an affine reconstruction),
then find the symmetric positive-definite ``L = Q Q^T`` for which the rows of ``M Q`` satisfy the
camera's orthonormality constraints (metric upgrade), and finally fix the gauge so that the first
camera's rotation is the identity.

Missing observations (a point not seen in some views, ``NaN`` in ``uv``): the rank-3 fit is then
made on the observed entries only, with the translations as unknowns (the image centroids are not
known), by alternating least squares (cameras given points, points given cameras), started from
Tomasi & Kanade's own remedy for occlusions: factorise a complete sub-block, then grow it, each new
view's camera from 4 known points, each new point from 2 known views. Each view needs 4 points,
each point 2 views.

The metric upgrade (:func:`metric_upgrade`) is shared with the Quan--Kanade line factorisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

# Relative size under which the third singular value marks a rank-deficient (planar or collinear)
# configuration: well above double-precision round-off (~1e-16) of the SVD, far below any
# non-degenerate scene with pixel-level noise.
_RANK_TOL = 1e-9

# Alternation with missing data: stop when no fitted image point moves by more than this fraction
# of the image spread in an iteration (1e-12 of ~100 px: far below any noise, and above the
# round-off floor of ~1e-14 px the iteration reaches on exact data)
_ALTERNATION_TOL = 1e-12
MAX_ALTERNATIONS = 5000

# Relative eigenvalue under which the linear estimate of L = Q Q^T is treated as not positive
# definite: a smaller eigenvalue would give a Q whose inverse amplifies round-off by > 1e6.
_PD_TOL = 1e-12


@dataclass
class TomasiKanadeResult:
    """Metric structure and motion from orthographic point tracks.

    Attributes
    ----------
    status : str
        ``"ok"``; ``"upgrade_clipped"`` if the linear estimate of ``Q Q^T`` was not positive
        definite and was replaced by the nearest positive-definite solution of the same constraints;
        ``"not_converged"`` if the alternation over missing points stopped at its iteration limit
        (usable, less accurate); ``"degenerate"`` if the tracks have rank < 3 (planar scene or one view direction) or the
        views do not fix the metric upgrade (e.g. only two views). Arrays are then still filled
        but must not be trusted.
    message : str
        Human-readable explanation of the status.
    usable : bool
        ``status != "degenerate"``.
    points : (n_points, 3) array
        Structure in the frame of the first camera (its rows x, y and the viewing direction),
        centred on the centroid, in the units of the image coordinates. Unique only up to the
        mirror image ``diag(1, 1, -1)`` (Necker reversal) for orthographic data.
    R_cam_world : (n_views, 3, 3) array
        Rotations; rows 0 and 1 are the image axes, row 2 the viewing direction. ``R_cam_world[0]``
        is the identity.
    scale : (n_views,) array
        Per-view scale ``s_f`` (all ones for ``camera="orthographic"``).
    t_image : (n_views, 2) array
        Image position of the structure's centroid, pixels.
    M_metric : (n_views, 2, 3) array
        Upgraded camera rows ``s_f R_f[:2]`` before orthonormalisation, so that
        ``uv ~ M_metric @ points + t_image`` reproduces the rank-3 fit exactly.
    singular_values : (min(2F, P),) array
        Singular values of the centred measurement matrix (missing entries from the fit).
    rms_residual_px : float
        RMS of the rank-3 residual over all observed image coordinates, pixels.
    sigma_px : float
        Noise standard deviation estimated from the rank-3 residual with the degrees of freedom
        of the fit removed, pixels (nan if there are none left).
    alternations : int
        Iterations of :func:`alternate` (0: complete tracks, one SVD).
    """

    status: str
    message: str
    usable: bool
    points: np.ndarray
    R_cam_world: np.ndarray
    scale: np.ndarray
    t_image: np.ndarray
    M_metric: np.ndarray
    singular_values: np.ndarray
    rms_residual_px: float
    sigma_px: float
    alternations: int = 0


def check_tracks(uv, min_views=2, min_points=4, allow_missing=False):
    """Validate point tracks ``uv`` of shape ``(n_views, n_points, 2)`` and return them as float.

    With ``allow_missing`` a point missing from a view is ``NaN`` in both coordinates; every view
    must then see at least ``min_points`` points and every point be seen in at least 2 views.
    """
    uv = np.asarray(uv, dtype=float)
    if uv.ndim != 3 or uv.shape[2] != 2:
        raise ValueError(f"expected point tracks of shape (n_views, n_points, 2), got {uv.shape}")
    if uv.shape[0] < min_views or uv.shape[1] < min_points:
        raise ValueError(f"expected tracks (n_views, n_points, 2) with n_views >= {min_views} and "
                         f"n_points >= {min_points}, got "
                         f"{uv.shape[0]} views and {uv.shape[1]} points")
    nan = np.isnan(uv)
    if np.any(np.isinf(uv)) or (nan.any() and not allow_missing):
        raise ValueError("point tracks contain NaN or inf (missing points: NaN, with "
                         "allow_missing=True)")
    if not nan.any():
        return uv
    if np.any(nan[..., 0] != nan[..., 1]):
        raise ValueError("a missing observation must be NaN in both u and v")
    check_visibility(~nan[..., 0], min_points, 2, "point")
    return uv


def check_visibility(seen, per_view, views_per_feature, feature):
    """Raise ``ValueError`` naming the first view that sees fewer than ``per_view`` features, or
    the first feature (``"point"``, ``"line"``) seen in fewer than ``views_per_feature`` views;
    ``seen`` is ``(n_views, n_features)`` bool."""
    counts, views = seen.sum(axis=1), seen.sum(axis=0)
    if counts.min() < per_view:
        f = int(np.argmin(counts))
        raise ValueError(f"every view must see >= {per_view} {feature}s; view {f} sees "
                         f"{counts[f]}")
    if views.min() < views_per_feature:
        k = int(np.argmin(views))
        raise ValueError(f"every {feature} must be seen in >= {views_per_feature} views; "
                         f"{feature} {k} is seen in {views[k]}")


def _stack_rows(uv):
    """``(n_views, n_points, 2)`` -> the ``2F x P`` measurement matrix (u and v rows per view)."""
    return uv.transpose(0, 2, 1).reshape(2 * uv.shape[0], uv.shape[1])


def _whiten(X, translation=True):
    """``X (P, 3)`` centred (if the model has a ``translation``), with identity second moments: a
    change of the free gauge that keeps the alternation's normal equations well conditioned."""
    if translation:
        X = X - X.mean(axis=0)
    return X @ np.linalg.inv(np.linalg.cholesky(X.T @ X / len(X))).T


def cameras_given_points(X, uv, seen, translation=True):
    """Least-squares affine cameras ``uv ~ M_f X + t_f`` over each view's observed points.

    Parameters
    ----------
    X : (n_points, 3) array
    uv : (n_views, n_points, 2) array, pixels (values where not ``seen`` are ignored).
    seen : (n_views, n_points) bool array
    translation : bool
        False for the linear model ``uv ~ M_f X`` (``t`` is then zero).

    Returns
    -------
    M : (n_views, 2, 3) array, t : (n_views, 2) array, pixels.
    """
    w = seen.astype(float)
    Xh = np.column_stack([X, np.ones(len(X))]) if translation else X
    A = np.einsum("fp,pi,pj->fij", w, Xh, Xh)
    B = np.einsum("fp,pi,fpk->fik", w, Xh, np.where(seen[..., None], uv, 0.0))
    C = np.linalg.solve(A, B)  # (n_views, 4 or 3, 2) = [M^T; t^T]
    t = C[:, 3] if translation else np.zeros((len(C), 2))
    return C[:, :3].transpose(0, 2, 1), t


def points_given_cameras(M, t, uv, seen):
    """Least-squares points ``X_p`` from the views that observe them (shapes as in
    :func:`cameras_given_points`); returns ``(n_points, 3)``."""
    w = seen.astype(float)
    centred = np.where(seen[..., None], uv - t[:, None], 0.0)
    A = np.einsum("fp,fki,fkj->pij", w, M, M)
    B = np.einsum("fp,fki,fpk->pi", w, M, centred)
    return np.linalg.solve(A, B[..., None])[..., 0]


def complete_block(seen, min_points=6):
    """Views and points of a complete sub-block: the view seeing most points, then greedily the
    view that keeps most of the common points, while at least ``min_points`` stay common."""
    views = [int(np.argmax(seen.sum(axis=1)))]
    common = seen[views[0]].copy()
    while len(views) < len(seen):
        shared = (seen & common).sum(axis=1)
        shared[views] = -1
        f = int(np.argmax(shared))
        if shared[f] < min_points:
            break
        views.append(f)
        common &= seen[f]
    return views, np.flatnonzero(common)


def sequential_start(uv, seen, translation=True):
    """Structure for the alternation, grown as Tomasi & Kanade propose for occlusions.

    An SVD factorisation of a complete sub-block (:func:`complete_block`) gives its points; then,
    in turn, every view seeing 4 of the points known so far gets its camera from them, and every
    point seen by 2 of the cameras known so far is triangulated. Exact for exact data.

    Parameters
    ----------
    uv, seen : as for :func:`alternate`.
    translation : bool
        False for the linear model ``uv ~ M_f X`` (the block is not centred).

    Returns
    -------
    X : (n_points, 3) array, or None when the sub-block has fewer than 2 views or the growth stops
        before every point and view is reached (the views do not chain).
    """
    views, points = complete_block(seen)
    if len(views) < 2:
        return None
    block = uv[views][:, points]
    W = _stack_rows(block - block.mean(axis=1, keepdims=True) if translation else block)
    X = np.zeros((seen.shape[1], 3))
    X[points] = np.linalg.svd(W, full_matrices=False)[2][:3].T
    known_p = np.zeros(seen.shape[1], bool)
    known_p[points] = True
    M, t = np.zeros((len(seen), 2, 3)), np.zeros((len(seen), 2))
    while True:
        known_f = (seen & known_p).sum(axis=1) >= 4
        M[known_f], t[known_f] = cameras_given_points(X, uv[known_f], (seen & known_p)[known_f],
                                                      translation)
        new_p = ~known_p & ((seen & known_f[:, None]).sum(axis=0) >= 2)
        if not new_p.any():
            break
        X[new_p] = points_given_cameras(M, t, uv[:, new_p], (seen & known_f[:, None])[:, new_p])
        known_p |= new_p
    return X if known_p.all() and known_f.all() else None


def alternate(uv, seen, max_iterations=MAX_ALTERNATIONS, translation=True):
    """Rank-3 affine fit ``uv ~ M_f X_p + t_f`` on the observed entries only.

    Alternates :func:`cameras_given_points` and :func:`points_given_cameras`, started from
    :func:`sequential_start` (or, when the views do not chain, from the SVD of the centred matrix
    with each missing entry set to its view's mean); stops when the fitted image points move by
    less than ``_ALTERNATION_TOL`` of the image spread in an iteration.

    Parameters
    ----------
    uv : (n_views, n_points, 2) array
        Pixels; entries not ``seen`` are ignored.
    seen : (n_views, n_points) bool array
    max_iterations : int
    translation : bool
        False for the rank-3 linear model ``uv ~ M_f X_p`` (e.g. Quan-Kanade's rescaled line
        directions): ``t`` is zero and ``X`` not centred.

    Returns
    -------
    M : (n_views, 2, 3) array
    t : (n_views, 2) array
        Image of the structure's centroid, pixels.
    X : (n_points, 3) array
        Centred affine structure.
    iterations : int
    converged : bool
    """
    w = seen[..., None]
    mean = np.sum(np.where(w, uv, 0.0), axis=1) / seen.sum(axis=1)[:, None]
    if not translation:
        mean = np.zeros_like(mean)
    filled = np.where(w, uv, mean[:, None])
    X = sequential_start(uv, seen, translation)
    if X is None:
        X = np.linalg.svd(_stack_rows(filled - mean[:, None]), full_matrices=False)[2][:3].T
    spread = np.sqrt(np.mean(np.sum((filled - mean[:, None]) ** 2, axis=-1)[seen]))
    fit_prev, converged = filled, False
    for it in range(1, max_iterations + 1):
        M, t = cameras_given_points(_whiten(X, translation), uv, seen, translation)
        X = points_given_cameras(M, t, uv, seen)
        fit = np.einsum("fij,pj->fpi", M, X) + t[:, None]
        if np.abs(fit - fit_prev)[seen].max() < _ALTERNATION_TOL * spread:
            converged = True
            break
        fit_prev = fit
    c = X.mean(axis=0) if translation else np.zeros(3)
    return M, t + M @ c, X - c, it, converged


def affine_factorization(uv):
    """Rank-3 affine factorisation of point tracks, complete or with missing points.

    Parameters
    ----------
    uv : (n_views, n_points, 2) array
        Image points, pixels; ``NaN`` (both coordinates) where a point is not seen. Complete
        tracks are factorised by one SVD, partial ones by :func:`alternate`.

    Returns
    -------
    M : (n_views, 2, 3) array
        Affine camera rows (complete tracks: ``U_3 Sigma_3^(1/2)``).
    X : (n_points, 3) array
        Affine structure (complete tracks: ``Sigma_3^(1/2) V_3^T``, transposed), centred.
    t_image : (n_views, 2) array
        Image of the structure's centroid (complete tracks: each view's centroid), pixels.
    singular_values : (min(2F, P),) array
        Of the centred measurement matrix, missing entries taken from the fit.
    residual : (n_views, n_points, 2) array
        ``uv - (M X + t)``, pixels; ``NaN`` where not seen.
    iterations : int
        Alternations (0 for complete tracks).
    converged : bool
        False if the alternation stopped at ``MAX_ALTERNATIONS``.
    """
    uv = check_tracks(uv, allow_missing=True)
    seen = ~np.isnan(uv[..., 0])
    iterations, converged = 0, True
    if seen.all():
        t_image = uv.mean(axis=1)
        U, sig, Vt = np.linalg.svd(_stack_rows(uv - t_image[:, None, :]), full_matrices=False)
        root = np.sqrt(sig[:3])
        M = (U[:, :3] * root).reshape(-1, 2, 3)
        X = (root[:, None] * Vt[:3]).T
    else:
        M, t_image, X, iterations, converged = alternate(uv, seen)
    fit = np.einsum("fij,pj->fpi", M, X) + t_image[:, None]
    if not seen.all():
        sig = np.linalg.svd(_stack_rows(np.where(seen[..., None], uv, fit) - t_image[:, None]),
                            compute_uv=False)
    return M, X, t_image, sig, uv - fit, iterations, converged


def _sym_from_vec(l):
    """Symmetric 3x3 matrix from its 6 upper-triangle entries (xx, xy, xz, yy, yz, zz)."""
    return np.array([[l[0], l[1], l[2]], [l[1], l[3], l[4]], [l[2], l[4], l[5]]])


def _bilinear_row(a, b):
    """Row ``r`` with ``r @ l == a^T L b`` for ``L = _sym_from_vec(l)``; shape (..., 6)."""
    return np.stack([a[..., 0] * b[..., 0],
                     a[..., 0] * b[..., 1] + a[..., 1] * b[..., 0],
                     a[..., 0] * b[..., 2] + a[..., 2] * b[..., 0],
                     a[..., 1] * b[..., 1],
                     a[..., 1] * b[..., 2] + a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 2]], axis=-1)


def upgrade_constraints(M, KKt=None, per_view_scale=False):
    """Linear equations ``G l = h`` on ``L = Q Q^T`` from calibrated affine cameras.

    Each view's rows ``m1, m2`` must satisfy ``[m_a^T L m_b] = c_f KKt`` (section XI of
    Quan--Kanade; Tomasi--Kanade for ``KKt = I``).

    Parameters
    ----------
    M : (n_views, 2, 3) array
        Affine camera rows.
    KKt : (2, 2) array, optional
        Known ``K K^T`` of the affine intrinsics; the identity (square pixels, no skew) if omitted.
    per_view_scale : bool
        If false, ``c_f = 1`` for every view (orthographic, fixed scale). If true, the scale of each
        view is free (weak perspective): the equations become homogeneous and the first view's
        scale is fixed to 1.

    Returns
    -------
    G : (k, 6) array
    h : (k,) array
    """
    KKt = np.eye(2) if KKt is None else np.asarray(KKt, float)
    if KKt.shape != (2, 2):
        raise ValueError(f"expected KKt of shape (2, 2), got {KKt.shape}")
    m1, m2 = M[:, 0], M[:, 1]
    r11, r12, r22 = _bilinear_row(m1, m1), _bilinear_row(m1, m2), _bilinear_row(m2, m2)
    if not per_view_scale:
        G = np.concatenate([r11, r12, r22])
        h = np.concatenate([np.full(len(M), KKt[0, 0]), np.full(len(M), KKt[0, 1]),
                            np.full(len(M), KKt[1, 1])])
        return G, h
    # c_f eliminated: KKt[1,1] m1'Lm1 - KKt[0,0] m2'Lm2 = 0, KKt[0,1] m1'Lm1 - KKt[0,0] m1'Lm2 = 0
    G = np.concatenate([KKt[1, 1] * r11 - KKt[0, 0] * r22, KKt[0, 1] * r11 - KKt[0, 0] * r12,
                        r11[:1]])
    h = np.concatenate([np.zeros(2 * len(M)), [KKt[0, 0]]])
    return G, h


def metric_upgrade(M, KKt=None, per_view_scale=False):
    """Upgrade affine cameras to metric ones: the ``Q`` with ``M_f Q = c_f K R_f[:2]``.

    The linear least-squares solution for the symmetric ``L = Q Q^T`` is used when it is positive
    definite. Otherwise ``L`` is parametrised by its Cholesky factor, ``L = C C^T``, started from
    the eigenvalue-clipped linear estimate, and the same equations are solved by nonlinear least
    squares, so the result is always positive definite.

    Parameters
    ----------
    M : (n_views, 2, 3) array
        Affine camera rows, ``n_views >= 3``.
    KKt, per_view_scale
        See :func:`upgrade_constraints`.

    Returns
    -------
    Q : (3, 3) array
        Upgrade, ``Q = chol(L)``.
    status : str
        ``"ok"``, ``"upgrade_clipped"`` or ``"degenerate"`` (equations of rank < 6).
    message : str
    """
    M = np.asarray(M, float)
    if M.ndim != 3 or M.shape[1:] != (2, 3):
        raise ValueError(f"expected affine cameras of shape (n_views, 2, 3), got {M.shape}")
    G, h = upgrade_constraints(M, KKt, per_view_scale)
    l, _, rank, sv = np.linalg.lstsq(G, h, rcond=None)
    if rank < 6 or sv[-1] < _RANK_TOL * sv[0]:
        status, message = "degenerate", (f"the views fix only {rank} of the 6 entries of Q Q^T "
                                         "(at least 3 views in general position are needed)")
    else:
        status, message = "ok", "metric upgrade by linear least squares"
    L = _sym_from_vec(l)
    w, V = np.linalg.eigh(L)
    if w[0] > _PD_TOL * abs(w[-1]):
        return np.linalg.cholesky(L), status, message
    # start point: eigenvalues clipped to 1e-6 of the largest, small enough not to bias the start,
    # large enough for a well-conditioned Cholesky factor
    C0 = np.linalg.cholesky((V * np.maximum(w, 1e-6 * abs(w[-1]))) @ V.T)
    tril = np.tril_indices(3)

    def residual(c):
        C = np.zeros((3, 3))
        C[tril] = c
        return G @ _vec_from_sym(C @ C.T) - h

    fit = least_squares(residual, C0[tril], method="lm")
    C = np.zeros((3, 3))
    C[tril] = fit.x
    if status == "ok":
        status, message = "upgrade_clipped", ("the linear estimate of Q Q^T was not positive "
                                              "definite; solved over its Cholesky factor instead")
    return C, status, message


def _vec_from_sym(L):
    return np.array([L[0, 0], L[0, 1], L[0, 2], L[1, 1], L[1, 2], L[2, 2]])


def nearest_rotation(A):
    """Rotation matrix closest in Frobenius norm to each ``A`` of shape ``(..., 3, 3)``."""
    U, _, Vt = np.linalg.svd(A)
    d = np.sign(np.linalg.det(U @ Vt))
    return U @ (Vt * np.stack([np.ones_like(d), np.ones_like(d), d], -1)[..., :, None])


def rotations_from_rows(M_metric):
    """Full rotations ``[m1; m2; m1 x m2]`` (each normalised, then made orthonormal) and scales.

    Parameters
    ----------
    M_metric : (n_views, 2, 3) array
        Metric camera rows ``s_f R_f[:2]``.

    Returns
    -------
    R : (n_views, 3, 3) array
    scale : (n_views,) array
        ``s_f``, the mean length of the two rows.
    """
    scale = 0.5 * np.linalg.norm(M_metric, axis=2).sum(axis=1)
    rows = M_metric / np.linalg.norm(M_metric, axis=2, keepdims=True)
    R = np.concatenate([rows, np.cross(rows[:, 0], rows[:, 1])[:, None]], axis=1)
    return nearest_rotation(R), scale


def tomasi_kanade(uv, camera="orthographic"):
    """Metric shape and motion from point tracks (Tomasi & Kanade 1992).

    Parameters
    ----------
    uv : (n_views, n_points, 2) array
        Image points, pixels; ``NaN`` (both coordinates) where a point is not seen (then every
        view must see 4 points and every point be seen twice; see :func:`alternate`).
        At least 2 views and 4 points; 3 views are needed to fix the metric upgrade.
    camera : {"orthographic", "weak_perspective"}
        ``"orthographic"``: unit scale, structure in pixels. ``"weak_perspective"``: a free scale
        per view; the structure is in pixels of the first view.

    Returns
    -------
    TomasiKanadeResult
    """
    if camera not in ("orthographic", "weak_perspective"):
        raise ValueError(f"camera must be 'orthographic' or 'weak_perspective', got {camera!r}")
    M, X, t_image, sig, residual, iterations, converged = affine_factorization(uv)
    n_views, n_points = residual.shape[:2]
    observed = residual[~np.isnan(residual[..., 0])]
    rss = float(np.sum(observed ** 2))
    # 8 per affine camera and 3 per point, less the 12 of the affine gauge
    dof = observed.size - (8 * n_views + 3 * n_points - 12)
    sigma = float(np.sqrt(rss / dof)) if dof > 0 else float("nan")
    rms = float(np.sqrt(rss / observed.size))
    if sig[2] <= _RANK_TOL * sig[0]:
        status, message = "degenerate", ("the tracks have rank < 3: planar scene or a single "
                                         "viewing direction")
        Q = np.eye(3)
    else:
        Q, status, message = metric_upgrade(M, per_view_scale=(camera == "weak_perspective"))
    M_metric = M @ Q
    R, scale = rotations_from_rows(M_metric)
    # gauge: the first camera's rotation becomes the identity (and its scale 1)
    R0 = R[0]
    s0 = scale[0] if camera == "weak_perspective" else 1.0
    points = (np.linalg.solve(Q, X.T)).T @ R0.T * s0
    M_metric = M_metric @ R0.T / s0
    R = R @ R0.T
    scale = scale / s0 if camera == "weak_perspective" else np.ones(n_views)
    if iterations:
        message += (f"; missing points: rank-3 fit on the observed entries "
                    f"({observed.size // 2} of {n_views * n_points}), {iterations} alternations")
    if not converged and status == "ok":
        status = "not_converged"
        message += f" (stopped at the limit of {MAX_ALTERNATIONS}, not converged)"
    return TomasiKanadeResult(status=status, message=message, usable=(status != "degenerate"),
                              points=points, R_cam_world=R, scale=scale, t_image=t_image,
                              M_metric=M_metric, singular_values=sig, rms_residual_px=rms,
                              sigma_px=sigma, alternations=iterations)
