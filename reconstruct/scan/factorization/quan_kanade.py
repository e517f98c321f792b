"""Quan--Kanade (1997): affine structure from line correspondences with uncalibrated affine cameras.

An affine camera ``w = M x + t`` maps a 3D line direction ``d_x`` to the image direction
``d_w ~ M d_x`` (eq. 4): directions are points of ``P^2`` seen by a *one-dimensional projective
camera* ``M`` (2x3). So the affine reconstruction of line directions is a 2D projective
reconstruction of points, which three views determine through a 2x2x2 trilinear tensor.

Pipeline (section VIII, three views; section X, ``n`` views):

1. image directions ``u`` of the segments, points of ``P^1``;
2. the tensor ``T`` from ``>= 7`` lines in 3 views, linearly (eq. 9);
3. the 1D cameras in normal form from ``T`` -- two solutions (eq. 16--18);
4. the line directions by 2D projective reconstruction (section IV-C);
5. the translations of the affine cameras, linearly (eq. 20; section IX-C for ``n`` views);
6. the 3D lines from the pencil of interpretation planes (eq. 21), or with the directions of step 4
   kept, from two coordinates each by least squares (eq. 22; ``shape="minimal"``).

For ``n > 3`` views, the directions are rescaled (eq. 7/23) from anchor triplets ``(0, f, n-1)``
or from unit depths, whichever fits better, and the rescaled ``2n x m`` direction matrix is
factorised at rank 3 (section IX-B) with iterative rescaling. A known ``K K^T`` of
the affine cameras upgrades the result to Euclidean (section XI).

Conventions: segments are ``(n_views, n_lines, 2, 2)`` arrays of endpoints ``(u, v)`` in pixels
(``segments[f, l, e]`` is endpoint ``e`` of line ``l`` in view ``f``). An affine camera is returned
as a 2x4 matrix ``A`` with ``uv = A[:, :3] @ x + A[:, 3]``. 3D lines are a point (the one closest
to the origin of the reconstruction frame) and a unit direction.

Tensor indexing: ``T[i, j, k] = det(dual_i(M), dual_j(M'), dual_k(M''))`` with ``dual_0`` = second
row and ``dual_1`` = minus the first row (the paper's dualisation (12)). With this tensor the
paper's eqs. (17) and (18) hold for ``t_l = T[i, j, k]``, ``l = 1 + i + 2 j + 4 k`` (0-based ``i, j, k``);
the printed mapping ``l = 15 - (4k + 2j + i)`` lists the components in the opposite order and does
not satisfy (17) -- checked numerically in the tests.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from .tomasi_kanade import alternate, check_visibility, complete_block, metric_upgrade

# Largest accepted ratio of the fourth to the third singular value of the rescaled direction matrix
# W_D: the third measures the parallax of the directions (how far the views turn), the fourth the
# noise, and the error of the recovered rotations grows with their ratio (roughly 25-45 deg times
# it on the cube-lines preset). Measured there (8 views, 3 seeds): 4 deg steps 0.05 at 0.5 px
# (rotations within 4.4 deg) and 0.10 at 1 px (6.6 deg); 1 deg steps 0.17-0.21 at 0.5 px (up to
# 9.6 deg wrong on a 7 deg turn), 2 deg steps 0.17-0.21 at 1 px (up to 11.6 deg on 14 deg).
_PARALLAX_LIMIT = 0.15

# How the 3D lines are found once the cameras are known: "pencil", the pencil of interpretation
# planes (eq. 21, section VI-A: direction and position from one SVD); "minimal", the direction from
# the direction step and two coordinates by least squares (eq. 22, section VI-B)
SHAPES = ("pencil", "minimal")

# Statuses whose reconstruction must not be used
UNUSABLE = ("degenerate", "ill_conditioned")

# A discriminant of eq. (17) below this fraction of beta^2 is taken as a double root: round-off in
# the tensor (~1e-15 relative) cannot produce more, noise can make it slightly negative.
_DISC_TOL = 1e-12


@dataclass
class LineReconstruction:
    """Affine (or Euclidean, after :func:`euclidean_upgrade`) reconstruction of 3D lines.

    Attributes
    ----------
    status : str
        ``"ok"``; ``"complex_roots"`` if eq. (17) had no real root and the double root nearest to
        it was used (noise); ``"ambiguous"`` for three views when both solutions of eq. (17)
        explain the data equally well; ``"degenerate"`` when a linear system lost rank (too few
        lines, coplanar directions, a view seeing every line edge-on); ``"upgrade_clipped"``
        after a Euclidean upgrade whose linear estimate was not positive definite;
        ``"ill_conditioned"`` (n views) when the rescaled direction matrix's third singular value
        is not clearly above its fourth (the views turn too little for the noise: the depth axis
        of the reconstruction is noise).
    message : str
    usable : bool
        ``status not in UNUSABLE`` (``"degenerate"``, ``"ill_conditioned"``).
    cameras : (n_views, 2, 4) array
        Affine cameras in pixels: ``uv = cameras[f, :, :3] @ x + cameras[f, :, 3]``. The first
        camera maps the origin to the centroid of its segment midpoints.
    line_points : (n_lines, 3) array
        A point of each line, in the reconstruction frame.
    line_directions : (n_lines, 3) array
        Unit direction of each line.
    residual_px : float
        Average residual error as defined in section XII-A: mean distance, in pixels, of the
        midpoint of each image segment to the reprojection of its reconstructed 3D line.
    direction_singular_values : (k,) array
        Singular values of the rescaled direction matrix ``W_D`` (``n``-view factorisation) or of
        the 8-column tensor system (three views).
    """

    status: str
    message: str
    usable: bool
    cameras: np.ndarray
    line_points: np.ndarray
    line_directions: np.ndarray
    residual_px: float
    direction_singular_values: np.ndarray = field(default_factory=lambda: np.zeros(0))


# ------------------------------------------------------------------------------------------------
# input
# ------------------------------------------------------------------------------------------------
def check_segments(segments, min_views=3, min_lines=7, allow_missing=False):
    """Validate segments of shape ``(n_views, n_lines, 2, 2)`` and return them as float.

    With ``allow_missing`` a segment missing from a view is ``NaN`` in all four coordinates; every
    view must then see ``min_lines`` lines and every line be seen in 3 views (a line seen twice
    gives no constraint on the cameras: two interpretation planes always meet).
    """
    segments = np.asarray(segments, dtype=float)
    if segments.ndim != 4 or segments.shape[2:] != (2, 2):
        raise ValueError("expected segments of shape (n_views, n_lines, 2, 2) (endpoints u, v in "
                         f"pixels), got {segments.shape}")
    if segments.shape[0] < min_views or segments.shape[1] < min_lines:
        raise ValueError(f"expected segments (n_views, n_lines, 2, 2) with n_views >= {min_views}"
                         f" and n_lines >= {min_lines}, got {segments.shape}")
    nan = np.isnan(segments).reshape(segments.shape[:2] + (4,))
    if np.any(np.isinf(segments)) or (nan.any() and not allow_missing):
        raise ValueError("segments contain NaN or inf (missing segments: NaN, with "
                         "allow_missing=True)")
    if nan.any():
        if np.any(nan.any(axis=-1) != nan.all(axis=-1)):
            raise ValueError("a missing segment must be NaN in all four coordinates")
        check_visibility(~nan[..., 0], min_lines, 3, "line")
    length = np.linalg.norm(segments[:, :, 1] - segments[:, :, 0], axis=-1)
    if np.any(length == 0):
        raise ValueError("every segment must have two distinct endpoints")
    return segments


def image_directions(segments):
    """Unit image directions ``w2 - w1`` of the segments, shape ``(n_views, n_lines, 2)``."""
    d = segments[:, :, 1] - segments[:, :, 0]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def image_lines(segments):
    """Homogeneous image lines ``l = (n, -n . w)``, unit normal ``n``, ``(n_views, n_lines, 3)``.

    ``l @ (u, v, 1) = 0`` on the line; ``l @ (u, v, 1)`` is the signed distance in pixels.
    """
    d = image_directions(segments)
    n = np.stack([-d[..., 1], d[..., 0]], axis=-1)
    mid = segments.mean(axis=2)
    return np.concatenate([n, -np.sum(n * mid, axis=-1, keepdims=True)], axis=-1)


def fit_line(points):
    """Total-least-squares line through image points.

    Parameters
    ----------
    points : (k, 2) array, k >= 2
        Pixels.

    Returns
    -------
    segment : (2, 2) array
        The orthogonal projections onto the fitted line of the two extreme points along it, i.e.
        the fitted segment's endpoints, pixels.
    """
    points = np.asarray(points, float)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
        raise ValueError(f"expected points of shape (k, 2) with k >= 2, got {points.shape}")
    c = points.mean(axis=0)
    _, _, Vt = np.linalg.svd(points - c)
    d = Vt[0]
    s = (points - c) @ d
    return np.stack([c + s.min() * d, c + s.max() * d])


# ------------------------------------------------------------------------------------------------
# the one-dimensional camera and its trilinear tensor
# ------------------------------------------------------------------------------------------------
def _dual_row(M, i):
    """The dualisation (12): index 0 -> second row, index 1 -> minus the first row."""
    return M[1] if i == 0 else -M[0]


def tensor_from_cameras(M1, M2, M3):
    """The 2x2x2 trilinear tensor (eq. 10--12) of three 1D cameras (each 2x3)."""
    T = np.empty((2, 2, 2))
    for i, j, k in itertools.product(range(2), repeat=3):
        T[i, j, k] = np.linalg.det(np.stack([_dual_row(M1, i), _dual_row(M2, j),
                                             _dual_row(M3, k)]))
    return T


def trilinear_rows(u1, u2, u3):
    """Rows of the linear system (9) on ``T.ravel()``: ``sum T_ijk u_i u'_j u''_k``, (m, 8)."""
    return np.einsum("mi,mj,mk->mijk", u1, u2, u3).reshape(len(u1), 8)


def estimate_tensor(u1, u2, u3):
    """Linear estimate of the trilinear tensor from ``m >= 7`` point triplets of ``P^1`` (eq. 9).

    Parameters
    ----------
    u1, u2, u3 : (m, 2) arrays
        Image directions of the same lines in three views (any scale).

    Returns
    -------
    T : (2, 2, 2) array, unit Frobenius norm.
    singular_values : (8,) array
        Of the normalised ``m x 8`` system; the last is ~0 for consistent data, and a small
        second-to-last marks a degenerate configuration.
    """
    rows = trilinear_rows(*(u / np.linalg.norm(u, axis=1, keepdims=True) for u in (u1, u2, u3)))
    _, sig, Vt = np.linalg.svd(rows, full_matrices=True)
    sig = np.concatenate([sig, np.zeros(8 - len(sig))])
    return Vt[-1].reshape(2, 2, 2), sig


def _homogeneous_quadratic_roots(alpha, beta, gamma):
    """Real directions ``(a1, a2)`` with ``alpha a1^2 + beta a1 a2 + gamma a2^2 = 0``.

    Returns the two unit roots and whether the discriminant was negative (then both are the
    double root nearest to the data).
    """
    disc = beta * beta - 4 * alpha * gamma
    complex_ = disc < -_DISC_TOL * (beta * beta + abs(alpha * gamma))
    sq = np.sqrt(max(disc, 0.0))
    if abs(alpha) >= abs(gamma):  # roots in r = a1 / a2
        roots = [np.array([(-beta + s) / (2 * alpha), 1.0]) for s in (sq, -sq)]
    else:  # roots in r = a2 / a1
        roots = [np.array([1.0, (-beta + s) / (2 * gamma)]) for s in (sq, -sq)]
    return [r / np.linalg.norm(r) for r in roots], bool(complex_)


def cameras_from_tensor(T):
    """The two sets of 1D cameras in normal form (13--14) consistent with a tensor (eq. 16--18).

    ``M = (I 0)``, ``M' = [[a1, rho a1, -a2], [a2, rho a2, a1]]`` and ``M''`` solved linearly.

    Parameters
    ----------
    T : (2, 2, 2) array

    Returns
    -------
    solutions : list of two (3, 2, 3) arrays
        ``[M, M', M'']`` for each root of eq. (17).
    complex_roots : bool
        True if eq. (17) had no real root (noise) and its double root was used for both.
    """
    t = {1 + i + 2 * j + 4 * k: T[i, j, k] for i, j, k in itertools.product(range(2), repeat=3)}
    alpha = t[3] * t[8] - t[4] * t[7]
    beta = t[2] * t[7] + t[4] * t[5] - t[1] * t[8] - t[3] * t[6]
    gamma = t[1] * t[6] - t[2] * t[5]
    roots, complex_ = _homogeneous_quadratic_roots(alpha, beta, gamma)
    solutions = []
    for a1, a2 in roots:
        # eq. (18) for k = 0 and its twin for k = 1, in the least-squares sense
        c = np.array([t[3] * a1 - t[1] * a2, t[7] * a1 - t[5] * a2])
        d = np.array([t[2] * a2 - t[4] * a1, t[6] * a2 - t[8] * a1])
        rho = -float(c @ d) / float(c @ c)
        M1 = np.array([[1.0, 0, 0], [0, 1.0, 0]])
        M2 = np.array([[a1, rho * a1, -a2], [a2, rho * a2, a1]])
        solutions.append(np.stack([M1, M2, _third_camera(T, a1, a2, rho)]))
    return solutions, complex_


def _third_camera(T, a1, a2, rho):
    """``M''`` from the tensor given ``M = (I 0)`` and ``M'`` (the linear system (16)).

    For each ``k`` the dual row ``q = dual_k(M'')`` satisfies four equations linear in ``q``:
    ``T[0, 0, k] = a1 q_x - a2 q_z``, ``T[0, 1, k] = a2 q_x + a1 q_z``,
    ``T[1, 0, k] = a1 q_y - rho a2 q_z``, ``T[1, 1, k] = a2 q_y + rho a1 q_z``.
    """
    A = np.array([[a1, 0, -a2], [a2, 0, a1], [0, a1, -rho * a2], [0, a2, rho * a1]])
    q = [np.linalg.lstsq(A, np.array([T[0, 0, k], T[0, 1, k], T[1, 0, k], T[1, 1, k]]),
                         rcond=None)[0] for k in range(2)]
    return np.stack([-q[1], q[0]])  # dual_0 = row 2, dual_1 = -row 1


def reconstruct_directions(cameras, u):
    """2D projective reconstruction of ``P^2`` points (3D line directions), section IV-C.

    Parameters
    ----------
    cameras : (n_views, 2, 3) array
        1D cameras.
    u : (n_views, m, 2) array
        Image directions.

    Returns
    -------
    x : (m, 3) array
        Unit directions, each from ``(u_1 m_2 - u_2 m_1) . x = 0`` over all views.
    """
    rows = u[:, :, 0, None] * cameras[:, None, 1] - u[:, :, 1, None] * cameras[:, None, 0]
    rows = np.nan_to_num(rows / np.linalg.norm(rows, axis=-1, keepdims=True))  # unseen: no row
    _, _, Vt = np.linalg.svd(rows.transpose(1, 0, 2))
    return Vt[:, -1]


def projective_depths(cameras, u, x):
    """Scale factors ``lambda`` with ``lambda u = M x`` (least squares), shape ``(n_views, m)``."""
    Mx = np.einsum("fij,mj->fmi", cameras, x)
    return np.sum(Mx * u, axis=-1) / np.sum(u * u, axis=-1)


# ------------------------------------------------------------------------------------------------
# translations and lines
# ------------------------------------------------------------------------------------------------
def _plane_normals(M, lines):
    """Interpretation-plane normals ``M_f^T n`` (eq. 19), ``(n_views, m, 3)``."""
    return np.einsum("fij,fmi->fmj", M, lines[..., :2])


def translation_system(M, lines):
    """The homogeneous system ``W_T tau = 0`` of eq. (20) / section IX-C.

    Unknowns ``tau = (t0, t_2, ..., t_n)``: the first camera's translation is ``(0, 0, t0)``, the
    others ``t_f = (t_f1, t_f2, t_f3)`` are homogeneous (camera ``[[M_f, t_f12], [0, t_f3]]``).
    For every line and every triplet of :func:`view_triplets` (consecutive views only, as in the
    paper, is ill-conditioned for close views), the three 3x3 minors of the plane matrix made of
    two normal columns and the fourth column vanish.

    Parameters
    ----------
    M : (n_views, 2, 3) array
        1D cameras (the rows of the affine cameras, up to a scale per view).
    lines : (n_views, m, 3) array
        Homogeneous image lines with unit normals.

    Returns
    -------
    W_T : (3 m n_triplets, 1 + 3 (n_views - 1)) array
    """
    n_views, m = lines.shape[:2]
    normals = _plane_normals(M, lines)
    # each plane is homogeneous: scale its whole 4-vector so that the normal has unit length
    inv_len = 1.0 / np.linalg.norm(normals, axis=-1, keepdims=True)
    normals, lines = normals * inv_len, lines * inv_len
    rows = []
    for views in view_triplets(n_views):
        N = normals[list(views)].transpose(1, 0, 2)  # (m, 3 views, 3)
        for a, b in ((0, 1), (0, 2), (1, 2)):
            P = N[:, :, [a, b]]  # (m, 3, 2)
            cof = np.stack([P[:, 1, 0] * P[:, 2, 1] - P[:, 2, 0] * P[:, 1, 1],
                            -(P[:, 0, 0] * P[:, 2, 1] - P[:, 2, 0] * P[:, 0, 1]),
                            P[:, 0, 0] * P[:, 1, 1] - P[:, 1, 0] * P[:, 0, 1]], axis=1)
            R = np.zeros((m, 1 + 3 * (n_views - 1)))
            for r, v in enumerate(views):
                coef = cof[:, r, None] * lines[v]
                if v == 0:
                    R[:, 0] += coef[:, 2]
                else:
                    R[:, 1 + 3 * (v - 1):1 + 3 * v] += coef
            R[~np.all(np.isfinite(R), axis=1)] = 0.0  # a line missing from a view of the triplet
            rows.append(R)
    return np.concatenate(rows)


def solve_translations(M, lines):
    """Affine-camera translations from the 1D cameras and the image lines (eq. 20).

    Besides the overall scale, eq. (20) leaves one more freedom: shifting the whole
    reconstruction along the viewing direction ``k`` of the first camera (``M_1 k = 0``) changes
    every other ``t_f12`` by ``M_f k`` and leaves every image unchanged. We fix it by requiring
    ``tau`` orthogonal to that null direction.

    Returns
    -------
    cameras : (n_views, 2, 4) array
        Inhomogeneous affine cameras ``[M_f / t_f3, t_f12 / t_f3]``.
    singular_values : array
        Of ``W_T`` restricted to the gauge; the last is ~0 for consistent data.
    """
    n_views = M.shape[0]
    W_T = translation_system(M, lines)
    k0 = np.linalg.svd(M[0])[2][-1]
    g = np.zeros(W_T.shape[1])
    for v in range(1, n_views):
        g[1 + 3 * (v - 1):3 * v] = M[v] @ k0
    basis = np.linalg.svd(g[None, :])[2][1:].T  # orthonormal basis of g's complement
    _, sig, Vt = np.linalg.svd(W_T @ basis, full_matrices=False)
    tau = basis @ Vt[-1]
    t = np.zeros((n_views, 3))
    t[0, 2] = tau[0]
    t[1:] = tau[1:].reshape(n_views - 1, 3)
    cameras = np.concatenate([M, t[:, :2, None]], axis=2) / t[:, 2, None, None]
    return cameras, sig


def interpretation_planes(cameras, lines):
    """The pencil ``W_P`` of each line: its interpretation planes ``l^T P`` with unit normals.

    Parameters
    ----------
    cameras : (n_views, 2, 4) array
        Inhomogeneous affine cameras.
    lines : (n_views, m, 3) array
        Homogeneous image lines.

    Returns
    -------
    W_P : (m, n_views, 4) array
        Planes ``(n, c)``, ``n . x + c = 0``, ``|n| = 1`` (``c`` a distance); zero where the line
        is not seen (``NaN`` image line).
    """
    P = np.concatenate([cameras, np.tile([0.0, 0, 0, 1], (len(cameras), 1, 1))], axis=1)
    W_P = np.einsum("fmi,fij->mfj", lines, P)
    return np.nan_to_num(W_P / np.linalg.norm(W_P[..., :3], axis=-1, keepdims=True))


def lines_from_planes(cameras, lines):
    """3D lines from the pencils of interpretation planes (eq. 21).

    Parameters
    ----------
    cameras : (n_views, 2, 4) array
        Inhomogeneous affine cameras.
    lines : (n_views, m, 3) array
        Homogeneous image lines.

    Returns
    -------
    points : (m, 3) array
        Point of each line closest to the origin.
    directions : (m, 3) array
        Unit directions.
    """
    W_P = interpretation_planes(cameras, lines)
    _, _, Vt = np.linalg.svd(W_P)
    v3, v4 = Vt[:, 2], Vt[:, 3]
    direction = v4[:, 3, None] * v3[:, :3] - v3[:, 3, None] * v4[:, :3]
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    # the combination with the larger fourth coordinate gives a finite point
    pick = np.abs(v3[:, 3]) >= np.abs(v4[:, 3])
    h = np.where(pick[:, None], v3, v4)
    X = h[:, :3] / h[:, 3, None]
    X -= np.sum(X * direction, axis=1, keepdims=True) * direction
    return X, direction


def lines_minimal(cameras, lines, directions):
    """3D lines in the minimal representation (section VI-B, eq. 22), directions given.

    Each line keeps its direction from the direction step (the 2D projective reconstruction, or
    the rank-3 factorisation) and only its crossing with the coordinate plane ``x_k = 0`` is
    solved, ``k`` the direction's largest component (the paper's choice among its three
    representations): every interpretation plane ``(n, c)`` of the pencil holds that crossing
    point ``q``, ``n_i q_i + n_j q_j = -c``, one equation per view, solved by least squares.

    Parameters
    ----------
    cameras : (n_views, 2, 4) array
        Inhomogeneous affine cameras.
    lines : (n_views, m, 3) array
        Homogeneous image lines.
    directions : (m, 3) array
        Line directions (any scale) in the frame of ``cameras``.

    Returns
    -------
    points : (m, 3) array
        Point of each line closest to the origin.
    directions : (m, 3) array
        The given directions, unit length.
    """
    d = np.asarray(directions, float)
    if d.shape != (lines.shape[1], 3):
        raise ValueError(f"expected directions of shape ({lines.shape[1]}, 3), got {d.shape}")
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    W_P = interpretation_planes(cameras, lines)
    k = np.argmax(np.abs(d), axis=1)
    ij = np.array([[1, 2], [0, 2], [0, 1]])[k]  # the two coordinates kept free, (m, 2)
    A = np.take_along_axis(W_P[..., :3], ij[:, None, :], axis=2)  # (m, n_views, 2)
    q = np.einsum("mij,mj->mi", np.linalg.pinv(A), -W_P[..., 3])  # least squares, each line
    X = np.zeros((len(d), 3))
    np.put_along_axis(X, ij, q, axis=1)
    X -= np.sum(X * d, axis=1, keepdims=True) * d
    return X, d


def project_lines(cameras, points, directions):
    """Image lines (unit normals) of 3D lines under affine cameras, ``(n_views, m, 3)``."""
    p = np.einsum("fij,mj->fmi", cameras[:, :, :3], points) + cameras[:, None, :, 3]
    d = np.einsum("fij,mj->fmi", cameras[:, :, :3], directions)
    n = np.stack([-d[..., 1], d[..., 0]], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return np.concatenate([n, -np.sum(n * p, axis=-1, keepdims=True)], axis=-1)


def average_residual_px(cameras, points, directions, segments):
    """Section XII-A's error: mean distance (pixels) of segment midpoints to reprojected lines."""
    proj = project_lines(cameras, points, directions)
    mid = segments.mean(axis=2)
    return float(np.nanmean(np.abs(np.sum(proj[..., :2] * mid, axis=-1) + proj[..., 2])))


def segment_endpoints_3d(rec, segments, view=0):
    """3D segments: endpoints of one view's image segments carried onto the reconstructed lines.

    As in section XII-B: each image segment's endpoints are projected orthogonally onto the
    reprojected line, then back-projected to the 3D line.

    Parameters
    ----------
    rec : LineReconstruction
    segments : (n_views, n_lines, 2, 2) array
        The image segments the reconstruction was made from, pixels.
    view : int
        Which view's endpoints to use.

    Returns
    -------
    endpoints : (n_lines, 2, 3) array
        ``NaN`` for the lines ``view`` does not see.
    """
    segments = check_segments(segments, min_views=1, min_lines=1, allow_missing=True)
    if segments.shape[:2] != (len(rec.cameras), len(rec.line_points)):
        raise ValueError(f"expected segments of shape ({len(rec.cameras)}, "
                         f"{len(rec.line_points)}, 2, 2), got {segments.shape}")
    if not 0 <= view < len(rec.cameras):
        raise ValueError(f"view must lie in [0, {len(rec.cameras)}), got {view}")
    A, t = rec.cameras[view, :, :3], rec.cameras[view, :, 3]
    w0 = rec.line_points @ A.T + t  # (m, 2)
    dw = rec.line_directions @ A.T
    s = np.einsum("mei,mi->me", segments[view] - w0[:, None], dw) / np.sum(dw * dw, -1)[:, None]
    return rec.line_points[:, None] + s[..., None] * rec.line_directions[:, None]


# ------------------------------------------------------------------------------------------------
# image normalisation (Hartley): centre each view on its segment midpoints, unit RMS radius
# ------------------------------------------------------------------------------------------------
def _normalise(segments):
    mid = segments.mean(axis=2)
    centre = np.nanmean(mid, axis=1)  # (n_views, 2), over the segments each view sees
    scale = 1.0 / np.sqrt(np.nanmean(np.sum((mid - centre[:, None]) ** 2, axis=-1), axis=1))
    return (segments - centre[:, None, None]) * scale[:, None, None, None], centre, scale


def _denormalise_cameras(cameras, centre, scale):
    """Undo ``w' = s (w - c)``: ``w = A' x / s + (t' / s + c)``."""
    out = cameras / scale[:, None, None]
    out[:, :, 3] += centre
    return out


def _check_shape(shape):
    if shape not in SHAPES:
        raise ValueError(f"shape must be one of {SHAPES}, got {shape!r}")


def _finish(M, segments_n, segments, centre, scale, status, message, sig, shape):
    lines_n = image_lines(segments_n)
    cams_n, _ = solve_translations(M, lines_n)
    if shape == "pencil":
        X, d = lines_from_planes(cams_n, lines_n)
    else:
        d = reconstruct_directions(cams_n[:, :, :3], image_directions(segments_n))
        X, d = lines_minimal(cams_n, lines_n, d)
    cameras = _denormalise_cameras(cams_n, centre, scale)
    res = average_residual_px(cameras, X, d, segments)
    return LineReconstruction(status=status, message=message, usable=(status not in UNUSABLE),
                              cameras=cameras, line_points=X, line_directions=d,
                              residual_px=res, direction_singular_values=sig)


# ------------------------------------------------------------------------------------------------
# the algorithms
# ------------------------------------------------------------------------------------------------
def quan_kanade_three_views(segments, shape="pencil"):
    """The linear 7-line x 3-view algorithm (section VIII): both solutions.

    Parameters
    ----------
    segments : (3, n_lines, 2, 2) array, n_lines >= 7
        Endpoints of corresponding image segments, pixels.
    shape : {"pencil", "minimal"}
        The last step, the 3D lines: eq. (21) or eq. (22), see :data:`SHAPES`.

    Returns
    -------
    solutions : tuple of two LineReconstruction
        One per root of eq. (17), the one with the smaller :attr:`residual_px` first. Their
        status is ``"ambiguous"`` when both residuals are equal to round-off (with exactly 7
        lines, or noise-free data, the data cannot tell them apart).
    """
    _check_shape(shape)
    segments = check_segments(segments, min_views=3, min_lines=7)
    if segments.shape[0] != 3:
        raise ValueError(f"expected segments of shape (3, n_lines, 2, 2), got {segments.shape}")
    seg_n, centre, scale = _normalise(segments)
    u = image_directions(seg_n)
    T, sig = estimate_tensor(u[0], u[1], u[2])
    status, message = "ok", "three-view linear solution"
    if sig[-2] < 1e-10 * sig[0]:  # a second null vector: the tensor is not determined
        status, message = "degenerate", "the lines do not determine the trilinear tensor"
    solutions, complex_ = cameras_from_tensor(T)
    if complex_ and status == "ok":
        status, message = "complex_roots", "eq. (17) had no real root; used its double root"
    results = [_finish(Ms, seg_n, segments, centre, scale, status, message, sig, shape)
               for Ms in solutions]
    results.sort(key=lambda r: r.residual_px)
    # residuals this close (relative to the image size) cannot discriminate the two solutions
    if abs(results[1].residual_px - results[0].residual_px) < 1e-9 * (1 + results[1].residual_px):
        for r in results:
            if r.status == "ok":
                r.status, r.message = "ambiguous", "both solutions of eq. (17) fit the data"
    return tuple(results)


def view_triplets(n_views):
    """Triplets ``(f, f + s, f + 2 s)`` of views for every stride ``s >= 1``.

    Consecutive triplets alone (the paper's ``W_T``) are ill-conditioned when neighbouring views
    are close; wider strides add well-conditioned minors (whose rows are naturally larger).
    """
    return [(f, f + s, f + 2 * s) for s in range(1, n_views) for f in range(n_views - 2 * s)]


def _anchor_depths(u, f):
    """Projective depths of views ``0, f, n-1`` from the triplet ``(0, f, n-1)``: for each of the
    two solutions of eq. (17), an array ``(2, m)`` of ``lambda_f / lambda_0`` and
    ``lambda_{n-1} / lambda_0``; plus the tensor's singular values and the complex-root flag."""
    trip = u[[0, f, len(u) - 1]]
    T, sig = estimate_tensor(*trip)
    solutions, complex_ = cameras_from_tensor(T)
    out = []
    for Ms in solutions:
        lam = projective_depths(Ms, trip, reconstruct_directions(Ms, trip))
        out.append(lam[1:] / lam[0])
    return out, sig, complex_


def _disagreement(a, b):
    """``1 - |cos|`` between two ratio vectors that must be proportional when both are right."""
    return 1 - abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))


def _choose_solutions(depths):
    """Pick one solution per anchor triplet ``(0, f, n-1)``.

    All triplets share the ratio ``lambda_{n-1} / lambda_0``, which the true solutions give
    proportionally for all lines. For each solution of the first triplet, every other triplet takes
    its best-agreeing solution; the first triplet's solution with the smaller total disagreement
    wins.

    Returns
    -------
    choice : list of int
    cost : float
        Total disagreement of the choice (0 for noise-free data).
    """
    best = None
    for s0 in range(2):
        ref = depths[0][s0][1]
        choice, cost = [s0], 0.0
        for d in depths[1:]:
            c = [_disagreement(ref, d[s][1]) for s in range(2)]
            choice.append(int(np.argmin(c)))
            cost += min(c)
        if best is None or cost < best[1]:
            best = (choice, cost)
    return best


def _rank3(u, lam):
    """Rank-3 factorisation of the rescaled direction matrix ``W_D`` (section IX-B).

    Each line's column and each view's pair of rows is scaled to unit RMS first: both scales are
    free (per-line scale of ``x``, per-view scale of the 1D camera), and balancing them keeps one
    line or view from dominating the fit. With lines missing from some views (``NaN`` in ``u``)
    the rank-3 fit is made on the observed entries (:func:`tomasi_kanade.alternate` without
    translation) and the singular values are those of ``W_D`` with the fit in the missing entries.
    """
    W = lam[:, :, None] * u  # (n_views, m, 2)
    W = W / np.sqrt(np.nanmean(np.sum(W * W, axis=-1), axis=1))[:, None, None]
    W = W / np.sqrt(np.nanmean(np.sum(W * W, axis=-1), axis=0))[None, :, None]
    seen = ~np.isnan(W[..., 0])
    if not seen.all():
        M, _, x, _, _ = alternate(W, seen, translation=False)
        W = np.where(seen[..., None], W, np.einsum("fij,mj->fmi", M, x))
        return M, x, np.linalg.svd(W.transpose(0, 2, 1).reshape(2 * len(u), -1), compute_uv=False)
    W_D = W.transpose(0, 2, 1).reshape(2 * len(u), -1)
    U, sig, Vt = np.linalg.svd(W_D, full_matrices=False)
    M = (U[:, :3] * np.sqrt(sig[:3])).reshape(len(u), 2, 3)
    x = (np.sqrt(sig[:3])[:, None] * Vt[:3]).T
    return M, x, sig


def factor_directions(u, lam, refine_iterations):
    """1D cameras from rescaled directions, optionally refining the scale factors.

    Parameters
    ----------
    u : (n_views, m, 2) array
        Unit image directions.
    lam : (n_views, m) array
        Initial projective depths (from the triplets).
    refine_iterations : int
        Number of alternations "rank-3 fit / depths that best match it" (the iterative projective
        factorisation of Sturm & Triggs, also Oliensis & Werman's section 4); 0 gives the paper's
        one-shot factorisation.

    Returns
    -------
    M : (n_views, 2, 3) array
    singular_values : array
        Of the final ``W_D``.
    """
    M, x, sig = _rank3(u, lam)
    for _ in range(refine_iterations):
        lam = projective_depths(M, u, x)
        M, x, sig = _rank3(u, lam)
    return M, sig


def triplet_depths(u):
    """Initial projective depths ``(n_views, m)`` from the anchor triplets ``(0, f, n-1)``.

    The two solutions of eq. (17) of each triplet are told apart by the ratio
    ``lambda_{n-1} / lambda_0`` that all triplets share; view ``n-1`` takes the mean of those
    consistent ratios. No ratios are chained.

    Returns
    -------
    lam : (n_views, m) array
    degenerate : str
        Empty, or a message naming a triplet that does not determine its tensor.
    n_complex : int
        Triplets whose eq. (17) had no real root (their double root was used).
    """
    n_views, m = u.shape[:2]
    depths, n_complex, degenerate = [], 0, ""
    for f in range(1, n_views - 1):
        d, sig, complex_ = _anchor_depths(u, f)
        if sig[-2] < 1e-10 * sig[0]:
            degenerate = f"views (0, {f}, {n_views - 1}) do not determine the tensor"
        n_complex += complex_
        depths.append(d)
    choice, _ = _choose_solutions(depths)
    lam = np.ones((n_views, m))
    ref = depths[0][choice[0]][1]
    last = []
    for f, (d, s) in enumerate(zip(depths, choice), start=1):
        lam[f] = d[s][0]
        # the shared ratio, brought to the scale of the first triplet before averaging
        last.append(d[s][1] * (ref @ d[s][1]) / (d[s][1] @ d[s][1]))
    lam[-1] = np.mean(last, axis=0)
    return lam, degenerate, n_complex


def unit_depths(u):
    """Initial projective depths ``(n_views, m)`` of magnitude 1, for views that turn little.

    With ``lambda u = M x`` and unit ``u``, ``|lambda_f| = |M_f x|`` changes by the cosine of the
    angle the views turn, so 1 is right to first order; the sign of each line's direction is
    carried from view to view (consecutive views see a line's direction nearly unchanged, so a
    negative dot product means the segment's endpoints are listed the other way round).
    """
    sign, last = np.ones((len(u), u.shape[1])), u[0]
    for f in range(1, len(u)):
        # a line missing from a view (NaN) keeps its sign and its last seen direction
        sign[f] = np.where(np.sum(u[f] * last, axis=-1) < 0, -sign[f - 1], sign[f - 1])
        last = np.where(np.isnan(u[f]), last, u[f])
    return sign


def camera_from_directions(u, x):
    """A 1D camera ``M`` (2x3) with ``M x_l ~ u_l`` for ``k >= 5`` lines, linearly.

    Each line gives ``u_1 (m_2 . x) - u_2 (m_1 . x) = 0``, homogeneous in the six entries.

    Parameters
    ----------
    u : (k, 2) array, image directions; x : (k, 3) array, line directions.

    Returns
    -------
    M : (2, 3) array, unit Frobenius norm.
    """
    rows = np.concatenate([-u[:, 1:] * x, u[:, :1] * x], axis=1)
    rows /= np.linalg.norm(rows, axis=1, keepdims=True)
    return np.linalg.svd(rows)[2][-1].reshape(2, 3)


def sequential_depths(segments_n):
    """Initial projective depths ``(n_views, m)`` for lines missing from some views (``NaN``).

    The complete-data algorithm on a complete sub-block (:func:`tomasi_kanade.complete_block`,
    7 lines common to its views: :func:`quan_kanade_three_views`' better solution, or
    :func:`quan_kanade`) gives its 1D cameras and directions; then, in turn, every view seeing 5
    known directions gets its camera (:func:`camera_from_directions`) and every line seen by 2
    known cameras its direction (:func:`reconstruct_directions`). Exact for exact data.

    Parameters
    ----------
    segments_n : (n_views, m, 2, 2) array, normalised endpoints (``NaN`` where not seen).

    Returns
    -------
    lam : (n_views, m) array (``NaN`` where a line is not seen), or None when the sub-block has
        fewer than 3 views or the views do not chain.
    """
    u = image_directions(segments_n)
    seen = ~np.isnan(u[..., 0])
    views, lines = complete_block(seen, min_points=7)
    if len(views) < 3:
        return None
    views = sorted(views)
    block = segments_n[views][:, lines]
    rec = quan_kanade_three_views(block)[0] if len(views) == 3 else quan_kanade(block)
    M, x = np.zeros((len(u), 2, 3)), np.zeros((u.shape[1], 3))
    M[views], x[lines] = rec.cameras[:, :, :3], rec.line_directions
    known_f, known_l = np.zeros(len(u), bool), np.zeros(u.shape[1], bool)
    known_f[views], known_l[lines] = True, True
    while True:
        new_f = ~known_f & ((seen & known_l).sum(axis=1) >= 5)
        for f in np.flatnonzero(new_f):
            use = seen[f] & known_l
            M[f] = camera_from_directions(u[f, use], x[use])
        known_f |= new_f
        new_l = ~known_l & ((seen & known_f[:, None]).sum(axis=0) >= 2)
        if not (new_f.any() or new_l.any()):
            break
        x[new_l] = reconstruct_directions(M, np.where(known_f[:, None, None], u[:, new_l], np.nan))
        known_l |= new_l
    if not (known_f.all() and known_l.all()):
        return None
    return projective_depths(M, u, x)


def quan_kanade(segments, refine_iterations=20, shape="pencil"):
    """Line-based factorisation over ``n >= 4`` views (section X).

    The directions are rescaled (eq. 7) from two starts, and the one whose reconstruction fits the
    segments better (:attr:`LineReconstruction.residual_px`) is kept:

    * the paper's, by triplets of views: :func:`triplet_depths`, each view ``f`` with the triplet
      ``(0, f, n-1)`` (no ratios chained; every triplet has the widest baseline ``(0, n-1)`` of an
      ordered sequence);
    * unit depths (:func:`unit_depths`), right to first order in the rotation between views. With
      noise and a few degrees between views the triplet tensors are barely determined (the
      last two singular values of their system (9) within a factor 2), their depths are noise and
      the iteration cannot recover from them; unit depths then give the better fit.

    The rescaled ``2n x m`` matrix is factorised at rank 3 (and refined, see
    :func:`factor_directions`), the translations solved from the minors of
    :func:`view_triplets`, and the lines from their pencils of planes.

    Parameters
    ----------
    segments : (n_views, n_lines, 2, 2) array, n_views >= 4, n_lines >= 7
        Endpoints of corresponding image segments, pixels; ``NaN`` (all four coordinates) where a
        line is not seen, each view then seeing 7 lines and each line seen in 3 views. With
        missing lines only the unit-depth start is used (the anchor triplets need every line in
        their three views), the rank-3 fits are made on the observed entries, and each triplet's
        translation equations and each line's pencil use the views that see the line.
    refine_iterations : int
        See :func:`factor_directions`; 0 is the paper's one-shot algorithm (then only the
        triplet start is used; not with missing lines), the default 20 is beyond the paper
        (docs/factorization.md).
    shape : {"pencil", "minimal"}
        The last step, the 3D lines: eq. (21) or eq. (22), see :data:`SHAPES`.

    Returns
    -------
    LineReconstruction
        Affine reconstruction (up to a 3D affine transform). Status ``"ill_conditioned"`` (not
        usable) when the fourth singular value of the rescaled direction matrix exceeds half its
        third: the views turn too little for the noise.
    """
    if int(refine_iterations) != refine_iterations or refine_iterations < 0:
        raise ValueError("refine_iterations must be a non-negative integer, got "
                         f"{refine_iterations!r}")
    _check_shape(shape)
    segments = check_segments(segments, min_views=4, min_lines=7, allow_missing=True)
    n_views = segments.shape[0]
    n_missing = int(np.isnan(segments[..., 0, 0]).sum())
    if n_missing and not refine_iterations:
        raise ValueError("missing segments need refine_iterations >= 1 (the one-shot "
                         "factorisation rescales by triplets, which need every line)")
    seg_n, centre, scale = _normalise(segments)
    u = image_directions(seg_n)
    if n_missing:
        degenerate, n_complex = "", 0
        lam = sequential_depths(seg_n)
        starts = ([] if lam is None else [("sub-block", lam)]) + [("unit depths", unit_depths(u))]
    else:
        lam, degenerate, n_complex = triplet_depths(u)
        starts = [("triplets", lam)] + ([("unit depths", unit_depths(u))] if refine_iterations
                                        else [])
    results = []
    for name, lam0 in starts:
        M, sig_D = factor_directions(u, lam0, refine_iterations)
        status, message = "ok", f"line factorisation (start: {name})"
        if n_missing:
            message += (f"; {n_missing} of {u.shape[0] * u.shape[1]} segments missing, fit on "
                        "the observed ones")
        if name == "triplets" and n_complex:
            # only the initial depths of those triplets suffer; the rank-3 fit uses all views
            message += (f"; eq. (17) had no real root in {n_complex} of {n_views - 2} triplets "
                        "(noise), their double root was used")
        if degenerate:
            status, message = "degenerate", degenerate
        elif sig_D[2] < 1e-10 * sig_D[0]:
            status, message = "degenerate", ("the rescaled directions have rank < 3 (coplanar "
                                             "lines)")
        elif len(sig_D) > 3 and sig_D[3] > _PARALLAX_LIMIT * sig_D[2]:
            status, message = "ill_conditioned", (
                f"the rescaled directions' fourth singular value is {sig_D[3] / sig_D[2]:.2f} of "
                "the third, no clear rank 3: the views turn too little for the noise (the depth "
                "axis is not determined), or, without refinement, the triplet depths are wrong")
        results.append(_finish(M, seg_n, segments, centre, scale, status, message, sig_D, shape))
    return min(results, key=lambda r: r.residual_px)


def euclidean_upgrade(rec, KKt=None, per_view_scale=True):
    """Upgrade an affine line reconstruction with calibrated affine cameras (section XI).

    Parameters
    ----------
    rec : LineReconstruction
    KKt : (2, 2) array, optional
        Known ``K K^T`` of the cameras (identity: square pixels, no skew).
    per_view_scale : bool
        True for weak perspective (scale free in each view), false for a common scale.

    Returns
    -------
    LineReconstruction
        Euclidean up to a similarity; the ``status`` carries the upgrade's status (a linear
        estimate of ``X X^T`` that is not positive definite is replaced by a Cholesky-parametrised
        least-squares solution).
    """
    Q, status, message = metric_upgrade(rec.cameras[:, :, :3], KKt, per_view_scale)
    cameras = rec.cameras.copy()
    cameras[:, :, :3] = rec.cameras[:, :, :3] @ Q
    X = np.linalg.solve(Q, rec.line_points.T).T
    d = np.linalg.solve(Q, rec.line_directions.T).T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    X -= np.sum(X * d, axis=1, keepdims=True) * d
    if rec.status != "ok":
        status, message = rec.status, rec.message
    else:
        message = f"{rec.message}; {message}"
    return LineReconstruction(status=status, message=message, usable=(status not in UNUSABLE),
                              cameras=cameras, line_points=X, line_directions=d,
                              residual_px=rec.residual_px,
                              direction_singular_values=rec.direction_singular_values)
