"""Oliensis & Werman (2000), section 4: the uncalibrated (projective) variant, for points.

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

Computed in coordinates normalised by a similarity (reference points centred, RMS radius 0.3 as
for a calibrated ~0.6 rad field of view); the results are given back in pixels.

Not done: the line part of section 4 (``M_H`` acting on the line normals).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruct.factorization.oliensis_werman import (_motion_constraints, _structure,
                                                       factor_shift_matrix, has_rank_gap,
                                                       homogeneous, motion_from_flows,
                                                       noise_from_singular_values,
                                                       rotate_image_points)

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

    ``q_i ~ homographies[i] @ (q_0; 1) - inverse_depth * t_uv[i]`` up to scale, for the reference
    points ``q_0``; ``homographies[0] = I``, ``t_uv[0] = 0``.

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
        ``d / Z + a x + b y + c`` for unknown ``d, a, b, c``.
    reprojection_rms_px, noise_rms_px : float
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


def _gauge_fixed_structure(E, q0, kappa):
    """Solve the constraints of eq. (10) for ``Theta (11, 3)`` within the 4-dimensional
    ambiguity, fixed by taking the inverse depths orthogonal to ``x, y, 1``; returns ``zeta``,
    and whether the solution space was 4-dimensional (beyond round-off) and the gauge unique."""
    none = np.zeros((0, 3))
    cons = _motion_constraints(E, q0, none, kappa)
    _, sig_c, Vt_c = np.linalg.svd(cons, full_matrices=False)
    candidates = np.stack([_structure(E @ v.reshape(3, -1).T, q0, none, kappa, np.zeros(0),
                                      np.zeros(0))[0] for v in Vt_c[-4:]], -1)  # (m, 4)
    plane = homogeneous(q0)  # (m, 3): x, y, 1
    _, sig_g, Vt_g = np.linalg.svd(plane.T @ candidates)
    zeta = candidates @ Vt_g[-1]
    posed = sig_c[-5] > 1e-9 * sig_c[0] and sig_g[-1] > 1e-9 * sig_g[0]
    return zeta, bool(posed)


def _pass(q, H, zeta, t, kappa):
    """One pass in normalised coordinates: new ``zeta``, ``t (n, 3)``, the homographies
    re-compensated, singular values of ``D_CH``, well-posedness."""
    q0 = q[0]
    qc = np.stack([rotate_image_points(np.linalg.inv(H[i]), q[i]) for i in range(1, len(q))])
    S = (qc - q0) * (1 - zeta[None, :, None] * t[1:, None, 2:3])
    D = np.concatenate([S[..., 0], S[..., 1]], axis=1)
    Psi = homography_flows(q0)
    vs, D_CH, sig, E = factor_shift_matrix(D, Psi)
    zeta, posed = _gauge_fixed_structure(E, q0, kappa)
    Phi = np.zeros((2 * len(q0), 3))
    Phi[:len(q0), 0] = Phi[len(q0):, 1] = -zeta
    Phi[:, 2] = np.concatenate([q0[:, 0], q0[:, 1]]) * np.tile(zeta, 2)
    t, dM, scale = motion_from_flows(D, D_CH, vs, Phi, Psi)
    step = np.zeros((len(q), 3, 3))
    for k, (r, c) in enumerate(_HOMOGRAPHY_ENTRIES):
        step[:, r, c] = dM[:, k]
    H = np.einsum("fij,fjk->fik", H, np.eye(3) + step)
    return zeta * scale, t, H, np.abs(dM).max(), sig, bool(has_rank_gap(sig) and posed)


def _check_inputs(points_uv):
    points_uv = np.asarray(points_uv, float)
    if points_uv.ndim != 3 or points_uv.shape[2] != 2:
        raise ValueError(f"expected points_uv of shape (n_images, n_points, 2), got "
                         f"{points_uv.shape}")
    if points_uv.shape[0] < 4:
        raise ValueError(f"expected n_images >= 4 (three camera centres besides the reference, "
                         f"not coplanar), got {points_uv.shape[0]}")
    # 2 m shifts per image against 8 homography and 3 translation flows, and a unique gauge
    if points_uv.shape[1] < 8:
        raise ValueError(f"expected at least 8 points, got {points_uv.shape[1]}")
    if not np.all(np.isfinite(points_uv)):
        raise ValueError("points_uv contain NaN or inf (missing data is not supported)")
    return points_uv


def oliensis_werman_projective(points_uv, *, max_iterations=50):
    """Projective structure and motion from points over a short uncalibrated sequence.

    Parameters
    ----------
    points_uv : (n_images, n_points, 2) array
        Pixel coordinates; image 0 is the reference. Calibrations may differ between images.
    max_iterations : int
        Passes (3.6); 1 gives the first-order estimate.

    Returns
    -------
    ProjectiveResult
    """
    uv = _check_inputs(points_uv)
    if int(max_iterations) != max_iterations or max_iterations < 1:
        raise ValueError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    n = len(uv)
    N = similarity_normaliser(uv[0])
    q = uv * N[0, 0] + N[:2, 2]
    kappa = _NORMALISED_RADIUS
    H = plane_homographies(q)
    zeta, t = np.zeros(q.shape[1]), np.zeros((n, 3))
    status, message = "not_converged", f"still changing after {max_iterations} passes"
    for it in range(1, max_iterations + 1):
        zeta, t_new, H, dM, sig, well_posed = _pass(q, H, zeta, t, kappa)
        change = max(dM, np.abs(t_new - t).max())
        t = t_new
        worst = np.abs(np.outer(zeta, t[:, 2])).max()
        if not well_posed:
            status, message = "degenerate", ("the shift matrix shows no rank-3 structure, or the "
                                             "constraints leave other than the 4-parameter "
                                             "ambiguity (camera centres coplanar, too few "
                                             "points, or noise as large as the signal)")
            break
        if worst >= _SMALL_MOTION_LIMIT:
            status, message = "diverged", (f"the small-motion assumption broke down: |t_z / Z| "
                                           f"reached {worst:.2f}")
            break
        if change < _CONVERGED:
            status, message = "ok", f"converged after {it} passes"
            break
    # back to pixels: q_i ~ N^-1 H_i N (q_0 - zeta N^-1 t_i)
    N_inv = np.linalg.inv(N)
    H_uv = N_inv @ H @ N
    t_uv = t @ N_inv.T
    pred = np.einsum("fij,fmj->fmi", H_uv, homogeneous(uv[0])[None]
                     - zeta[None, :, None] * t_uv[:, None, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        rep = float(np.sqrt(np.mean((pred[..., :2] / pred[..., 2:] - uv) ** 2)))
    noise = noise_from_singular_values(sig, n - 1, 2 * q.shape[1] - 8) / N[0, 0]
    limit = _REPROJECTION_LIMIT * noise if np.isfinite(noise) else np.inf
    if status in ("ok", "not_converged") and rep > max(limit, _REPROJECTION_FLOOR_PX):
        status, message = "inconsistent", (f"the result reprojects with RMS {rep:.3g} px but the "
                                           f"shift matrix shows noise {noise:.3g} px: a wrong "
                                           "structure (coplanar camera centres?)")
    return ProjectiveResult(status=status, message=message,
                            usable=status in ("ok", "not_converged"), homographies=H_uv,
                            t_uv=t_uv, inverse_depth=zeta, reprojection_rms_px=rep,
                            noise_rms_px=noise, iterations=it, singular_values=sig)
