"""Oliensis & Werman (2000), section 4: the uncalibrated (projective) variant, points and lines.

Pixel coordinates, unknown and possibly varying calibrations ``K_i``. Instead of rotations, the
preliminary stage computes a planar homography from the reference image to every image by the
iteration of eq. (11) (rank-3 factorisation of the projectively scaled points), and compensates
for it. With ``q_i ~ K_i R (P - T)`` and ``P = Z K_0^-1 q_0``,

    q_i ~ M_i (q_0 - (1/Z) t),   M_i = K_i R K_0^-1,   t = K_0 T,

and compensating with the homography of any plane ``1/Z = n . q_0`` instead of ``M_i`` leaves
the same form with ``1/Z -> 1/Z - n . q_0`` and ``t -> t / (1 - n . t)``: the structure is
recoverable only up to ``1/Z -> d (1/Z) + a x + b y + c`` (the projective ambiguity the paper
cites from [27]) and each translation up to scale. ``H`` annihilates the 8 first-order homography
flows (the table of section 4) instead of the 3 rotational flows; the constraints on ``U`` (3x3)
and ``Omega`` (now 8x3) then have a 4-dimensional solution space, ``(d, a, b, c)``. We fix the
gauge by taking the inverse depths orthogonal to ``x``, ``y`` and ``1`` over the points (the
plane part is left in the homographies). Then, as in the calibrated algorithm, the translations
(:func:`.oliensis_werman.motion_from_flows`), the residual homographies, and the iteration of 3.6
(shifts times ``1 - t_z/Z``, homographies re-compensated) until nothing changes.

Lines (the part the paper describes): a line transforms by the inverse transpose of the point
homography, so it is compensated by ``H_i^T A_i`` and its 8 first-order flows are ``-dM^T A`` in
the upper/lower components; ``B`` takes the same ambiguity, ``B -> d B - (a, b, c)``. The
homographies come from the points, so at least 8 points are needed.

Computed in coordinates normalised by a similarity (reference points centred, RMS radius 0.3 as
for a calibrated ~0.6 rad field of view); the results are given back in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruct.scan.factorization.oliensis_werman import (_motion_constraints, _shift_matrix,
                                                       _structure, _translational_flows,
                                                       factor_shift_matrix, has_rank_gap,
                                                       homogeneous, line_frames, line_weights,
                                                       motion_from_flows,
                                                       noise_from_singular_values,
                                                       segment_normals)

# The 8 entries of a homography's first-order change dM (all but (3, 3)), in the order of the
# paper's table: F11, F12, F21, F22, G1, G2, J1, J2
_HOMOGRAPHY_ENTRIES = ((0, 0), (0, 1), (1, 0), (1, 1), (0, 2), (1, 2), (2, 0), (2, 1))

# RMS radius of the normalised reference points
_NORMALISED_RADIUS = 0.3

# Relative change below which the iterations (homographies of eq. 11; the passes of 3.6) stop
_CONVERGED = 1e-12

# as for the calibrated algorithm (see oliensis_werman)
_SMALL_MOTION_LIMIT = 0.9
_REPROJECTION_LIMIT = 3.0
_REPROJECTION_FLOOR_PX = 1e-6


@dataclass
class ProjectiveResult:
    """Projective structure and motion, in pixels of each image.

    ``q_i ~ homographies[i] @ ((q_0; 1) - inverse_depth * t_uv[i])`` up to scale, for the
    reference points ``q_0``; ``homographies[0] = I``, ``t_uv[0] = 0``.

    Attributes
    ----------
    status : str
        ``"ok"``, ``"not_converged"``, ``"degenerate"`` (no rank-3 structure or not exactly the
        4-dimensional ambiguity: coplanar camera centres, too few points, noise as large as the
        signal), ``"diverged"`` (``|t_z / Z|`` reached 0.9), ``"inconsistent"`` (reprojects worse
        than 3x the noise that the shift matrix shows).
    message : str
    usable : bool
    homographies : (n_images, 3, 3) array
        Reference to image i, pixels, for the plane that the gauge leaves (``inverse_depth``
        orthogonal to ``x, y, 1``).
    t_uv : (n_images, 3) array
        ``K_0 T_i`` up to the ambiguity (each up to scale); global scale
        ``mean_i |t_i|^2 = 1`` in normalised coordinates.
    inverse_depth : (n_points,) array
        ``d / Z + a u + b v + c`` for unknown ``d, a, b, c``.
    line_B_uv : (n_lines, 3) array
        Each line's ``B``: ``-B . (u, v, 1)`` is the inverse depth of the line's point imaged at
        ``(u, v)`` in the reference image, with the same ambiguity.
    reprojection_rms_px, noise_rms_px : float
        RMS of the point reprojection errors and the segment endpoints' distances to the
        predicted lines, pixels; the noise the singular values of ``D_CH`` show, per coordinate.
    iterations : int
    singular_values : (k,) array
        Of ``D_CH`` in the last pass.
    """

    status: str
    message: str
    usable: bool
    homographies: np.ndarray
    t_uv: np.ndarray
    inverse_depth: np.ndarray
    line_B_uv: np.ndarray
    reprojection_rms_px: float
    noise_rms_px: float
    iterations: int
    singular_values: np.ndarray


def homography_flows(q):
    """First-order flows of the 8 homography parameters at image points ``q (m, 2)``: ``(2 m, 8)``,
    the x displacements of all points, then the y displacements (the layout of ``S``).

    For ``M = I + eps E``, the image of ``M (q; 1)`` moves by ``eps ((E q)_xy - q (E q)_z)``.
    """
    qh = homogeneous(q)
    flows = np.zeros((2 * len(q), 8))
    for k, (r, c) in enumerate(_HOMOGRAPHY_ENTRIES):
        Eq = np.zeros((len(q), 3))
        Eq[:, r] = qh[:, c]
        d = Eq[:, :2] - q * Eq[:, 2:]
        flows[:, k] = np.concatenate([d[:, 0], d[:, 1]])
    return flows


def plane_homographies(q, max_iterations=200):
    """Homographies from the reference image to every image for the plane that best fits the
    points, by the iteration of eq. (11).

    Projective depths ``lambda`` start at 1; ``Gamma = [lambda q]`` (3 n_images x n_points) is
    factorised to rank 3 by the SVD, and each ``lambda`` is re-estimated by least squares against
    the rank-3 fit (then all rescaled to RMS 1: the criterion ``|Gamma^(4)|^2 / |Gamma|^2`` does
    not see the scale), until the criterion stops decreasing.

    Parameters
    ----------
    q : (n_images, n_points, 2) array
        Image points (normalised coordinates), ``n_points >= 4``.

    Returns
    -------
    (n_images, 3, 3) array
        ``M_i M_0^-1``, scaled to unit determinant; the first is ``I``.
    """
    n, m = q.shape[:2]
    qh = homogeneous(q)  # (n, m, 3)
    lam = np.ones((n, m))
    previous = np.inf
    for _ in range(max_iterations):
        Gamma = (lam[..., None] * qh).transpose(0, 2, 1).reshape(3 * n, m)
        U, s, Vt = np.linalg.svd(Gamma, full_matrices=False)
        M = U[:, :3] * s[:3]
        fit = (M @ Vt[:3]).reshape(n, 3, m).transpose(0, 2, 1)
        lam = np.sum(fit * qh, -1) / np.sum(qh * qh, -1)
        lam /= np.sqrt(np.mean(lam ** 2))
        ratio = np.sum(s[3:] ** 2) / np.sum(s ** 2)
        if previous - ratio <= _CONVERGED * max(ratio, 1e-300):
            break
        previous = ratio
    M = M.reshape(n, 3, 3)
    H = M @ np.linalg.inv(M[0])
    return H / np.cbrt(np.linalg.det(H))[:, None, None]


def similarity_normaliser(uv0):
    """``N (3, 3)``: centres the reference points ``uv0 (m, 2)`` and scales their RMS radius to
    0.3."""
    centre = uv0.mean(axis=0)
    scale = _NORMALISED_RADIUS / np.sqrt(np.mean(np.sum((uv0 - centre) ** 2, -1)))
    return np.array([[scale, 0, -scale * centre[0]], [0, scale, -scale * centre[1]], [0, 0, 1]])


def line_homography_flows(A0, w_up, w_lo):
    """First-order flows of the 8 homography parameters on the lines ``A0 (l, 3)`` (unit
    normals): ``(2 l, 8)``, weighted upper then lower components. A line transforms by the
    inverse transpose, ``(I + eps E)^-T A ~ A - eps E^T A`` (section 4)."""
    P_U, P_L = line_frames(A0)
    flows = np.zeros((2 * len(A0), 8))
    for k, (r, c) in enumerate(_HOMOGRAPHY_ENTRIES):
        dA = np.zeros_like(A0)
        dA[:, c] = -A0[:, r]  # -E^T A for E = e_r e_c^T
        flows[:, k] = np.concatenate([w_up * np.sum(dA * P_U, -1), w_lo * np.sum(dA * P_L, -1)])
    return flows


def _gauge_fixed_structure(E, q0, A0, kappa, w_up, w_lo):
    """Solve the constraints of eq. (10) for ``Theta (11, 3)`` within the 4-dimensional
    ambiguity, fixed by taking the points' inverse depths orthogonal to ``x, y, 1``; returns
    ``zeta``, the lines' ``B``, and whether the solution space was 4-dimensional (beyond
    round-off) and the gauge unique."""
    cons = _motion_constraints(E, q0, A0, kappa)
    _, sig_c, Vt_c = np.linalg.svd(cons, full_matrices=False)
    candidates = [_structure(E @ v.reshape(3, -1).T, q0, A0, kappa, w_up, w_lo)
                  for v in Vt_c[-4:]]
    zetas = np.stack([c[0] for c in candidates], -1)  # (m, 4)
    _, sig_g, Vt_g = np.linalg.svd(homogeneous(q0).T @ zetas)  # orthogonal to x, y, 1
    alpha = Vt_g[-1]
    B = np.einsum("k,kli->li", alpha, np.stack([c[1] for c in candidates]))
    posed = sig_c[-5] > 1e-9 * sig_c[0] and sig_g[-1] > 1e-9 * sig_g[0]
    return zetas @ alpha, B, bool(posed)


def _pass(q, A, H, zeta, B, t, kappa, w_up, w_lo):
    """One pass in normalised coordinates: new ``zeta``, ``B``, ``t (n, 3)``, the homographies
    re-compensated, the largest homography change, singular values of ``D_CH``,
    well-posedness."""
    n = len(q)
    no_lines, no_points = np.zeros((n, 0, 3)), np.zeros((n, 0, 2))
    # points are compensated by H^-1 * q (R^T * q with R = H^-T), lines by H^T A (R^T A, R = H)
    D = np.hstack([_shift_matrix(q, no_lines, np.swapaxes(np.linalg.inv(H), 1, 2), zeta,
                                 np.zeros((0, 3)), t, w_up[:0], w_lo[:0]),
                   _shift_matrix(no_points, A, H, np.zeros(0), B, t, w_up, w_lo)])
    Psi = np.vstack([homography_flows(q[0]), line_homography_flows(A[0], w_up, w_lo)])
    vs, D_CH, sig, E = factor_shift_matrix(D, Psi)
    zeta, B, posed = _gauge_fixed_structure(E, q[0], A[0], kappa, w_up, w_lo)
    t, dM, scale = motion_from_flows(D, D_CH, vs, _translational_flows(q[0], A[0], zeta, B, w_up,
                                                                        w_lo), Psi)
    step = np.zeros((n, 3, 3))
    for k, (r, c) in enumerate(_HOMOGRAPHY_ENTRIES):
        step[:, r, c] = dM[:, k]
    H = np.einsum("fij,fjk->fik", H, np.eye(3) + step)
    return (zeta * scale, B * scale, t, H, np.abs(dM).max(), sig,
            bool(has_rank_gap(sig) and posed))


def _check_inputs(points_uv, segments_uv):
    points_uv = np.asarray(points_uv, float)
    if points_uv.ndim != 3 or points_uv.shape[2] != 2:
        raise ValueError(f"expected points_uv of shape (n_images, n_points, 2), got "
                         f"{points_uv.shape}")
    n = points_uv.shape[0]
    if n < 4:
        raise ValueError(f"expected n_images >= 4 (three camera centres besides the reference, "
                         f"not coplanar), got {n}")
    # 2 m shifts per image against 8 homography and 3 translation flows, and a unique gauge
    if points_uv.shape[1] < 8:
        raise ValueError(f"expected at least 8 points, got {points_uv.shape[1]}")
    if segments_uv is None:
        segments_uv = np.zeros((n, 0, 2, 2))
    segments_uv = np.asarray(segments_uv, float)
    if segments_uv.ndim != 4 or segments_uv.shape[2:] != (2, 2) or segments_uv.shape[0] != n:
        raise ValueError(f"expected segments_uv of shape ({n}, n_lines, 2, 2), got "
                         f"{segments_uv.shape}")
    if np.any(np.linalg.norm(segments_uv[:, :, 1] - segments_uv[:, :, 0], axis=-1) == 0):
        raise ValueError("every segment must have two distinct endpoints")
    if not (np.all(np.isfinite(points_uv)) and np.all(np.isfinite(segments_uv))):
        raise ValueError("points_uv / segments_uv contain NaN or inf (missing data is not "
                         "supported)")
    return points_uv, segments_uv


def _reprojection(q, seg, H, t, zeta, B):
    """Point reprojection errors and segment endpoint distances to the predicted lines, in the
    normalised coordinates: ``q_i ~ H_i (q_0 - zeta t_i)``, ``A_i ~ H_i^-T (A - B (t.A) / (1 +
    t.B))`` (eq. 3 with section 2's sign of B, ``R -> H``, ``T -> t``)."""
    pred = np.einsum("fij,fmj->fmi", H, homogeneous(q[0])[None] - zeta[None, :, None] * t[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        r_points = (pred[..., :2] / pred[..., 2:] - q).ravel()
        A0 = segment_normals(seg[0])
        tA, tB = t @ A0.T, t @ B.T  # (n, l)
        A = A0[None] - B[None] * (tA / (1 + tB))[..., None]
        A = np.einsum("fij,fli->flj", np.linalg.inv(H), A)  # H^-T A
        ends = homogeneous(seg)  # (n, l, 2, 3)
        r_lines = (np.einsum("fli,flei->fle", A, ends)
                   / np.linalg.norm(A[..., :2], axis=-1)[..., None]).ravel()
    return np.concatenate([r_points, r_lines])


def oliensis_werman_projective(points_uv, segments_uv=None, *, line_weight=1.0,
                               max_iterations=50):
    """Projective structure and motion from points (and lines) over a short uncalibrated
    sequence.

    Parameters
    ----------
    points_uv : (n_images, n_points, 2) array
        Pixel coordinates, ``n_points >= 8`` (they give the homographies of eq. 11); image 0 is
        the reference. Calibrations may differ between images.
    segments_uv : (n_images, n_lines, 2, 2) array, optional
        Pixel endpoints of tracked line segments (only the lines need correspond).
    line_weight : float
        Multiplies the per-line weights of :func:`.oliensis_werman.line_weights`.
    max_iterations : int
        Passes (3.6); 1 gives the first-order estimate.

    Returns
    -------
    ProjectiveResult
    """
    uv, seg_uv = _check_inputs(points_uv, segments_uv)
    if int(max_iterations) != max_iterations or max_iterations < 1:
        raise ValueError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    if not line_weight > 0:
        raise ValueError(f"expected line_weight > 0, got {line_weight}")
    n = len(uv)
    N = similarity_normaliser(uv[0])
    q, seg = uv * N[0, 0] + N[:2, 2], seg_uv * N[0, 0] + N[:2, 2]
    A = segment_normals(seg)
    w_up, w_lo, _ = line_weights(seg[0])
    w_up, w_lo = w_up * line_weight, w_lo * line_weight
    kappa = _NORMALISED_RADIUS
    H = plane_homographies(q)
    zeta, B, t = np.zeros(q.shape[1]), np.zeros((A.shape[1], 3)), np.zeros((n, 3))
    status, message = "not_converged", f"still changing after {max_iterations} passes"
    for it in range(1, max_iterations + 1):
        zeta, B, t_new, H, dM, sig, well_posed = _pass(q, A, H, zeta, B, t, kappa, w_up, w_lo)
        change = max(dM, np.abs(t_new - t).max())
        t = t_new
        worst = max(np.abs(np.outer(zeta, t[:, 2])).max(), np.abs(B @ t.T).max(initial=0.0))
        if not well_posed:
            status, message = "degenerate", ("the shift matrix shows no rank-3 structure, or the "
                                             "constraints leave other than the 4-parameter "
                                             "ambiguity (camera centres coplanar, too few "
                                             "points, or noise as large as the signal)")
            break
        if worst >= _SMALL_MOTION_LIMIT:
            status, message = "diverged", (f"the small-motion assumption broke down: |t_z / Z| "
                                           f"or |B.t| reached {worst:.2f}")
            break
        if change < _CONVERGED:
            status, message = "ok", f"converged after {it} passes"
            break
    rep = float(np.sqrt(np.mean(_reprojection(q, seg, H, t, zeta, B) ** 2))) / N[0, 0]
    noise = noise_from_singular_values(sig, n - 1, 2 * q.shape[1] + 2 * A.shape[1] - 8) / N[0, 0]
    limit = _REPROJECTION_LIMIT * noise if np.isfinite(noise) else np.inf
    if status in ("ok", "not_converged") and rep > max(limit, _REPROJECTION_FLOOR_PX):
        status, message = "inconsistent", (f"the result reprojects with RMS {rep:.3g} px but the "
                                           f"shift matrix shows noise {noise:.3g} px: a wrong "
                                           "structure (coplanar camera centres?)")
    # back to pixels: q_i ~ N^-1 H_i N (q_0 - zeta N^-1 t_i), B . (u, v, 1) = (N^T B) . q
    N_inv = np.linalg.inv(N)
    return ProjectiveResult(status=status, message=message,
                            usable=status in ("ok", "not_converged"),
                            homographies=N_inv @ H @ N, t_uv=t @ N_inv.T, inverse_depth=zeta,
                            line_B_uv=B @ N, reprojection_rms_px=rep, noise_rms_px=noise,
                            iterations=it, singular_values=sig)
