"""Oliensis & Werman (2000): factorisation of points and lines under full perspective.

Calibrated cameras (focal length 1: image coordinates are ``x = X/Z, y = Y/Z``), a reference
image 0 and images ``i = 1 .. n-1`` related to it by ``P_i = R_i (P_0 - T_i)`` with small
translations (``|T| / Z_min`` up to ~1/3) and camera centres not in one plane.

Pipeline (section 3):

1. rotations by the Procrustes solution of eq. (1), then compensated (rotated back);
2. shift matrices: point displacements ``S`` (eq. 2) and line-normal displacements ``Lambda``
   (eq. 3--6, in the "upper"/"lower" components), stacked into ``D = [S, w_L Lambda]``;
3. ``H``, a product of three Householder reflections annihilating the rotational flows ``Psi``;
   ``D_CH = C^(-1/2) D H^T`` with ``C = I + 1 1^T`` (the shared noise of the reference image);
4. rank-3 SVD ``D_CH ~ M S^T``; the 3x3 ``U`` and ``Omega`` of eq. (10) from the linear
   constraints left after eliminating the structure; then the inverse depths ``1/Q_z`` of the
   points and the ``B`` of the lines, the translations, and the residual rotations (3.5);
5. bias corrections of 3.6 -- upper line components weighted by ``1/fov``, ``T_z`` by ``fov`` and
   ``Phi_z`` by ``1/fov`` -- and iteration: shifts multiplied by ``1 - T_z/Q_z`` (points) and
   ``1 + B.T`` (lines), rotations re-compensated, until nothing changes; optionally
   (``bas_relief=True``) the bas-relief-affected component of the structure, the common offset
   of ``1/Q_z`` and ``-B_z``, recomputed in every pass from the shift matrix with the rest fixed.

Sign of ``B``: section 2 defines ``B.Q = -1`` on the line, but 3.3 writes the homogeneous plane as
``(B; -1)``, i.e. ``B.Q = +1``, and derives eq. (3)--(4) and the correction ``1 - B.T`` with that
sign. We keep section 2's ``B.Q = -1`` (also used in section 4, ``B.(x, y, 1) = -1/Z``), for which
the exact line flow is ``A_i ~ R (A - B (T.A) / (1 + T.B))``: eq. (4) reads
``delta A ~ -(T.A) B + omega x A`` and the correction is ``1 + B.T``.

The intensity variant (3.4) is :mod:`.oliensis_werman_direct`, the uncalibrated variant (4), for
points, :mod:`.oliensis_werman_projective`; both use the steps shared here
(:func:`factor_shift_matrix`, :func:`solve_theta` / the constraints, :func:`motion_from_flows`).

A line is given by a segment in each image; its reference-image plane normal ``A`` (unit) and the
normal ``B`` of a second plane through it, with ``B.A = 0`` and ``B.Q = -1`` for its points ``Q``,
describe it in the reference camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Relative change of rotations and translations below which the iteration of 3.6 has converged:
# about 1000 times double-precision round-off of the SVDs involved.
_CONVERGED = 1e-12

# |T_z / Q_z| or |B.T| at which the correction factors 1 - T_z/Q_z, 1 + B.T of 3.6 approach 0 and
# the iteration is no longer a small-motion correction (the paper's real sequence reached 0.70)
_SMALL_MOTION_LIMIT = 0.9

# Minimum ratio of the third to the fourth singular value of D_CH for a rank-3 structure
_RANK_GAP = 2.0

# Largest accepted ratio of the result's reprojection RMS to the noise estimated from D_CH's
# singular values beyond rank 3: valid sequences leave 1.0-1.6 (tests; the method is not
# maximum likelihood), the wrong structures of degenerate sequences (coplanar camera centres seen
# nearly orthographically) leave tens to thousands
_REPROJECTION_LIMIT = 3.0

# Reprojection RMS, relative to the field of view, accepted whatever the noise estimate: a
# noise-free sequence is reconstructed to round-off (1e-13), so this only absorbs round-off
_REPROJECTION_FLOOR = 1e-9


@dataclass
class OliensisWermanResult:
    """Structure and motion in the reference camera's frame, up to one global scale.

    Attributes
    ----------
    status : str
        ``"ok"``; ``"not_converged"`` if the iteration of 3.6 stopped at ``max_iterations`` while
        still changing; ``"behind_camera"`` if some feature of the result lies behind a camera
        (mixed-sign depths: the signature of a degenerate sequence, e.g. camera centres on a
        circle seen nearly orthographically, where the iteration settles on a wrong structure);
        ``"inconsistent"`` if the result reprojects worse than ``3x`` the noise that the
        singular values of ``D_CH`` beyond rank 3 show (a wrong structure); ``"diverged"`` if it
        left the small-motion regime (a correction factor ``1 - T_z/Q_z`` or ``1 + B.T`` near 0);
        ``"degenerate"`` if the shift matrix shows no rank-3 structure (its third singular value
        within a factor 2 of the fourth: camera centres in one plane, too few features, or noise
        as large as the signal) or the constraints on ``U, Omega`` have no unique solution.
    message : str
    usable : bool
        ``status in ("ok", "not_converged")``.
    reprojection_rms : float
        RMS, per image coordinate in calibrated units, of the points' reprojection errors and the
        segment endpoints' distances to their reprojected lines, over all images.
    noise_rms : float
        The noise per image coordinate estimated from the singular values of ``D_CH`` beyond
        rank 3 (NaN with 4 images, where ``D_CH`` has only 3 rows).
    R_cam_ref : (n_images, 3, 3) array
        ``p_in_cam_i = R_cam_ref[i] @ (p_in_ref - c_cam_in_ref[i])``; ``R_cam_ref[0] = I``.
    c_cam_in_ref : (n_images, 3) array
        Camera centres ``T_i`` in the reference frame; ``c_cam_in_ref[0] = 0``. The global scale is
        fixed by ``mean_i |T_i|^2 = 1`` over ``i >= 1``.
    points : (n_points, 3) array
        ``Q_z (x_0, y_0, 1)`` in the reference frame, same scale.
    line_A, line_B : (n_lines, 3) arrays
        Unit reference plane normals ``A`` and the second plane normals ``B`` (``B.A = 0``).
    line_points, line_directions : (n_lines, 3) arrays
        The point of each line closest to the reference camera centre, ``-B/|B|^2``, and the unit
        direction ``A x B``.
    segment_endpoints : (n_lines, 2, 3) array
        The reference image's segment endpoints back-projected onto their 3D lines.
    iterations : int
        Passes of the basic algorithm made.
    singular_values : (k,) array
        Of ``D_CH`` in the last pass (rank 3 expected, so ``[3]/[2]`` measures the model misfit).
    """

    status: str
    message: str
    usable: bool
    reprojection_rms: float
    noise_rms: float
    R_cam_ref: np.ndarray
    c_cam_in_ref: np.ndarray
    points: np.ndarray
    line_A: np.ndarray
    line_B: np.ndarray
    line_points: np.ndarray
    line_directions: np.ndarray
    segment_endpoints: np.ndarray
    iterations: int
    singular_values: np.ndarray


# ------------------------------------------------------------------------------------------------
# small geometric helpers
# ------------------------------------------------------------------------------------------------
def homogeneous(q):
    """``(x, y) -> (x, y, 1)`` on the last axis."""
    return np.concatenate([q, np.ones(q.shape[:-1] + (1,))], axis=-1)


def rotate_image_points(R, q):
    """``R * q`` of the paper: the image of ``R (q; 1)``; ``R (3, 3)`` or ``(n, 3, 3)``,
    ``q (..., m, 2)``."""
    p = np.einsum("...ij,...mj->...mi", R, homogeneous(q))
    return p[..., :2] / p[..., 2:]


def rodrigues(w):
    """Rotation matrices ``exp([w]_x)`` for rotation vectors ``w (n, 3)`` in radians."""
    th = np.linalg.norm(w, axis=-1)[:, None, None]
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    small = th < 1e-8
    a = np.where(small, 1 - th ** 2 / 6, np.sin(th) / np.where(small, 1, th))
    b = np.where(small, 0.5 - th ** 2 / 24, (1 - np.cos(th)) / np.where(small, 1, th ** 2))
    return np.eye(3) + a * K + b * K @ K


def procrustes_rotation(a, b, weights):
    """Rotation ``R`` minimising ``sum_k w_k |b_k - R a_k|^2`` (Wahba's problem, eq. 1).

    Parameters
    ----------
    a, b : (k, 3) arrays
        Unit vectors in the reference image and in image i.
    weights : (k,) array
    """
    U, _, Vt = np.linalg.svd((weights[:, None] * b).T @ a)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def point_rotational_flows(q):
    """First-order rotational flows ``r1, r2, r3`` at image points ``q (m, 2)``: ``(3, m, 2)``."""
    x, y = q[:, 0], q[:, 1]
    return np.stack([np.stack([-x * y, -(1 + y * y)], -1),
                     np.stack([1 + x * x, x * y], -1),
                     np.stack([-y, x], -1)])


def line_frames(A):
    """Unit ``P_U = A x (z x A)`` ("upper") and ``P_L = z x A`` ("lower") for unit ``A (l, 3)``."""
    z = np.array([0.0, 0.0, 1.0])
    P_L = np.cross(z, A)
    P_L /= np.linalg.norm(P_L, axis=1, keepdims=True)
    P_U = np.cross(A, P_L)
    return P_U, P_L


# ------------------------------------------------------------------------------------------------
# Householder annihilator H and the noise correlation C
# ------------------------------------------------------------------------------------------------
def householder_annihilator(Psi):
    """``k`` Householder vectors whose product ``Q^T`` maps ``Psi (N, k)`` to upper-triangular
    form; ``H`` is then rows k.. of ``Q^T``: ``H Psi = 0``, ``H H^T = I``. Applying ``H`` costs
    O(N k). ``k = 3`` rotational flows (calibrated), 8 homography flows (section 4)."""
    X = np.array(Psi, dtype=float)
    vs = []
    for j in range(X.shape[1]):
        x = X[j:, j]
        v = x.copy()
        v[0] += np.copysign(np.linalg.norm(x), x[0] if x[0] != 0 else 1.0)
        v /= np.linalg.norm(v)
        X[j:] -= 2 * np.outer(v, v @ X[j:])
        vs.append(v)
    return vs


def apply_H(vs, X):
    """``H X`` for ``X (N, c)``: ``(N - k, c)`` with ``k = len(vs)``."""
    X = np.array(X, dtype=float)
    for j, v in enumerate(vs):
        X[j:] -= 2 * np.outer(v, v @ X[j:])
    return X[len(vs):]


def apply_Ht(vs, Y):
    """``H^T Y`` for ``Y (N - k, c)``: ``(N, c)``."""
    X = np.concatenate([np.zeros((len(vs), Y.shape[1])), Y])
    for j in range(len(vs) - 1, -1, -1):
        v = vs[j]
        X[j:] -= 2 * np.outer(v, v @ X[j:])
    return X


def c_inverse_sqrt(n):
    """``C^(-1/2)`` for ``C = I + 1 1^T`` of size n: eigenvalue ``1 + n`` along ``1``, else 1."""
    return np.eye(n) + ((1 + n) ** -0.5 - 1) * np.ones((n, n)) / n


def c_sqrt(n):
    """``C^(1/2)`` for ``C = I + 1 1^T`` of size n."""
    return np.eye(n) + ((1 + n) ** 0.5 - 1) * np.ones((n, n)) / n


# ------------------------------------------------------------------------------------------------
# input
# ------------------------------------------------------------------------------------------------
def _check_inputs(points_xy, segments_xy):
    if points_xy is None and segments_xy is None:
        raise ValueError("expected points_xy (n_images, n_points, 2) and/or segments_xy "
                         "(n_images, n_lines, 2, 2); got neither")
    n_images = None
    if points_xy is not None:
        points_xy = np.asarray(points_xy, float)
        if points_xy.ndim != 3 or points_xy.shape[2] != 2:
            raise ValueError("expected points_xy of shape (n_images, n_points, 2), got "
                             f"{points_xy.shape}")
        n_images = points_xy.shape[0]
    else:
        points_xy = np.zeros((0, 0, 2))
    if segments_xy is not None:
        segments_xy = np.asarray(segments_xy, float)
        if segments_xy.ndim != 4 or segments_xy.shape[2:] != (2, 2):
            raise ValueError("expected segments_xy of shape (n_images, n_lines, 2, 2), got "
                             f"{segments_xy.shape}")
        if n_images is not None and segments_xy.shape[0] != n_images:
            raise ValueError(f"points_xy has {n_images} images but segments_xy has "
                             f"{segments_xy.shape[0]}")
        n_images = segments_xy.shape[0]
        if np.any(np.linalg.norm(segments_xy[:, :, 1] - segments_xy[:, :, 0], axis=-1) == 0):
            raise ValueError("every segment must have two distinct endpoints")
    else:
        segments_xy = np.zeros((n_images, 0, 2, 2))
    if points_xy.shape[1] == 0:
        points_xy = np.zeros((n_images, 0, 2))
    if n_images < 4:
        raise ValueError(f"expected n_images >= 4 (three camera centres besides the reference, "
                         f"not coplanar), got {n_images}")
    if 2 * points_xy.shape[1] + 2 * segments_xy.shape[1] < 8:
        raise ValueError("expected at least 4 features (points count 2, lines 2), got "
                         f"{points_xy.shape[1]} points and {segments_xy.shape[1]} lines")
    if not (np.all(np.isfinite(points_xy)) and np.all(np.isfinite(segments_xy))):
        raise ValueError("points_xy / segments_xy contain NaN or inf (missing data is not "
                         "supported)")
    return points_xy, segments_xy


def segment_normals(segments_xy):
    """Unit interpretation-plane normals ``A = p1 x p2`` of segments ``(..., 2, 2)``, ``(..., 3)``.
    """
    A = np.cross(homogeneous(segments_xy[..., 0, :]), homogeneous(segments_xy[..., 1, :]))
    return A / np.linalg.norm(A, axis=-1, keepdims=True)


# ------------------------------------------------------------------------------------------------
# the algorithm
# ------------------------------------------------------------------------------------------------
def initial_rotations(q, A, line_rotation_weight):
    """Rotations of images 1.. relative to the reference by eq. (1); ``(n_images, 3, 3)``."""
    qh = homogeneous(q)
    qh /= np.linalg.norm(qh, axis=-1, keepdims=True)
    R = [np.eye(3)]
    for i in range(1, len(qh)):
        Ai = A[i] * np.sign(np.sum(A[i] * A[0], axis=-1, keepdims=True))
        a = np.concatenate([qh[0], A[0]])
        b = np.concatenate([qh[i], Ai])
        w = np.concatenate([np.ones(len(qh[0])), np.broadcast_to(line_rotation_weight, len(A[0]))])
        R.append(procrustes_rotation(a, b, w))
    return np.array(R)


def _shift_matrix(q, A, R, zeta, B, T, w_up, w_lo):
    """Rotation-compensated, translation-corrected shift matrix ``D`` (n_images - 1, N_tot).

    Columns: point x shifts, point y shifts, weighted upper and lower line components.
    """
    n = len(q)
    q0, A0 = q[0], A[0]
    qc = np.stack([rotate_image_points(R[i].T, q[i]) for i in range(1, n)])
    S = (qc - q0) * (1 - zeta[None, :, None] * T[1:, None, 2:3])
    Ac = np.einsum("fji,flj->fli", R[1:], A[1:])  # R_i^T A_i
    Ac = Ac / np.sum(Ac * A0, axis=-1, keepdims=True)  # gauge: (A_i - A_0) . A_0 = 0
    dA = (Ac - A0) * (1 + np.einsum("lj,fj->fl", B, T[1:]))[..., None]
    P_U, P_L = line_frames(A0)
    return np.concatenate([S[..., 0], S[..., 1], w_up * np.sum(dA * P_U, -1),
                           w_lo * np.sum(dA * P_L, -1)], axis=1)


def _rotational_flows(q0, A0, w_up, w_lo):
    """Total rotational flows ``Psi (N_tot, 3)`` (point flows, then weighted line flows, eq. 5)."""
    r = point_rotational_flows(q0)  # (3, m, 2)
    P_U, P_L = line_frames(A0)
    axes = np.eye(3)
    cross = np.cross(axes[:, None, :], A0[None, :, :])  # (3, l, 3): axis_a x A
    return np.concatenate([r[:, :, 0].T, r[:, :, 1].T,
                           w_up[:, None] * np.sum(cross * P_U, -1).T,
                           w_lo[:, None] * np.sum(cross * P_L, -1).T])


def _translational_flows(q0, A0, zeta, B, w_up, w_lo):
    """Total translational flows ``Phi (N_tot, 3)`` for given structure (eq. 2 and 6)."""
    m = len(q0)
    P_U, P_L = line_frames(A0)
    B_U, B_L = np.sum(B * P_U, -1), np.sum(B * P_L, -1)
    Phi = np.zeros((2 * m + 2 * len(A0), 3))
    Phi[:m, 0] = -zeta
    Phi[m:2 * m, 1] = -zeta
    Phi[:m, 2] = q0[:, 0] * zeta
    Phi[m:2 * m, 2] = q0[:, 1] * zeta
    Phi[2 * m:2 * m + len(A0)] = -(w_up * B_U)[:, None] * A0
    Phi[2 * m + len(A0):] = -(w_lo * B_L)[:, None] * A0
    return Phi


def _motion_constraints(E, q0, A0, kappa):
    """Linear constraints on ``Theta = (theta_x, theta_y, theta_z)``, ``theta_a = (U_a; Omega_a)``,
    left after eliminating ``1/Q_z`` and ``B`` from eq. (10) with ``Phi_z`` scaled by
    ``1/kappa``; ``E = [H^T S, Psi]`` (N_tot, c), ``c = 6`` (or 11 with the 8 homography flows
    of section 4). Returns (k, 3 c)."""
    m, n_l = len(q0), len(A0)
    Z = np.zeros((m, E.shape[1]))
    Ex, Ey = E[:m], E[m:2 * m]
    x, y = q0[:, :1] / kappa, q0[:, 1:] / kappa
    rows = [np.hstack([Ey, Z, Z]),            # Phi_x at y-entries is 0
            np.hstack([Z, Ex, Z]),            # Phi_y at x-entries is 0
            np.hstack([Ex, -Ey, Z]),          # Phi_x(x) = Phi_y(y) = -1/Q_z
            np.hstack([x * Ex, Z, Ex]),       # Phi_z(x) = -x Phi_x(x) (scaled)
            np.hstack([y * Ex, Z, Ey])]       # Phi_z(y) = -y Phi_x(x) (scaled)
    P_U, P_L = line_frames(A0)
    for Eb in (E[2 * m:2 * m + n_l], E[2 * m + n_l:]):
        # (Phi_x, Phi_y, kappa Phi_z') at each line row is parallel to A: orthogonal to P_U, P_L
        for P in (P_U, P_L):
            rows.append(np.hstack([P[:, :1] * Eb, P[:, 1:2] * Eb, kappa * P[:, 2:] * Eb]))
    # rows are left unnormalised: E's rows carry the data weights, so a feature's constraints
    # count in proportion to its weight (normalising them would give lines full weight whatever
    # w_L is)
    return np.vstack(rows)


def _structure(Phi_hat, q0, A0, kappa, w_up, w_lo):
    """Inverse depths and ``B`` from ``Phi_hat = E Theta`` (columns x, y, z scaled by 1/kappa)."""
    m, n_l = len(q0), len(A0)
    Phi = Phi_hat * np.array([1.0, 1.0, kappa])
    x, y = q0[:, 0], q0[:, 1]
    zeta = (-Phi[:m, 0] - Phi[m:2 * m, 1] + x * Phi[:m, 2] + y * Phi[m:2 * m, 2]) / (2 + x * x
                                                                                     + y * y)
    P_U, P_L = line_frames(A0)
    B_U = -np.sum(Phi[2 * m:2 * m + n_l] * A0, -1) / w_up
    B_L = -np.sum(Phi[2 * m + n_l:] * A0, -1) / w_lo
    return zeta, B_U[:, None] * P_U + B_L[:, None] * P_L


def bas_relief_offset(D, Phi, Phi_offset, Psi, max_steps=20):
    """The common offset ``c`` of the structure, ``1/Q_z -> 1/Q_z + c`` and ``B -> B - c z``,
    that best explains the shift matrix with the rest of the structure held fixed.

    This is the component that the bas-relief ambiguity leaves poorly determined (end of 3.6):
    its translational flow ``c (q T_z - [T]_2)`` is nearly a rotational flow over a small field of
    view, so ``H`` nearly annihilates it and noise mixes it into the factorisation's structure.
    It is recomputed by minimising ``|C^(-1/2) (D - T Phi(c)^T - omega Psi^T)|^2`` over ``c``
    and every image's ``T, omega``: Gauss--Newton in ``c`` with ``T, omega`` eliminated by
    linear least squares (the left factor ``C^(-1/2)`` does not change them).

    Parameters
    ----------
    D : (n_images - 1, N_tot) array
        Rotation-compensated, translation-corrected shift matrix.
    Phi, Phi_offset : (N_tot, 3) arrays
        Translational flows of the current structure and their derivative with respect to ``c``.
    Psi : (N_tot, 3) array
        Rotational flows.
    max_steps : int
        Gauss--Newton steps at most.

    Returns
    -------
    float
        ``c``, in the units of the structure behind ``Phi``.
    """
    if D.shape[1] != Phi.shape[0] or Phi.shape != Phi_offset.shape or Psi.shape != Phi.shape:
        raise ValueError(f"expected D (k, N), Phi, Phi_offset, Psi (N, 3); got {D.shape}, "
                         f"{Phi.shape}, {Phi_offset.shape}, {Psi.shape}")
    W = c_inverse_sqrt(len(D))
    WD = W @ D
    c = 0.0
    for _ in range(max_steps):
        G = np.hstack([Phi + c * Phi_offset, Psi])
        Qg = np.linalg.qr(G)[0]
        X = np.linalg.lstsq(G, D.T, rcond=None)[0].T  # [T, omega] per image
        r = WD - (WD @ Qg) @ Qg.T  # W D (I - P_G)
        J = W @ X[:, :3] @ Phi_offset.T
        J -= (J @ Qg) @ Qg.T
        denominator = np.sum(J * J)
        if not denominator > 0:
            return c
        step = np.sum(r * J) / denominator
        c += step
        if abs(step) <= _CONVERGED * np.abs(Phi).max():
            break
    return c


def _cheirality_votes(zeta, B, segments_xy0):
    """+1 per feature in front of the reference camera, -1 behind."""
    mid = homogeneous(segments_xy0.mean(axis=1))
    depth_sign = -np.sign(np.sum(B * mid, -1))  # Q = z (p; 1) with B.Q = -1
    return np.sum(np.sign(zeta)) + np.sum(depth_sign)


def _basic_pass(q, A, segments_xy, R, zeta, B, T, kappa, w_up, w_lo, bas_relief):
    """One pass of 3.5: returns zeta, B, T (n, 3), residual rotation vectors (n, 3), singular
    values of D_CH and whether the rank-3 / U-Omega steps were well-posed. ``bas_relief``
    recomputes the structure's common offset by :func:`bas_relief_offset`."""
    D = _shift_matrix(q, A, R, zeta, B, T, w_up, w_lo)
    Psi = _rotational_flows(q[0], A[0], w_up, w_lo)
    vs, D_CH, sig, E = factor_shift_matrix(D, Psi)
    Theta, theta_posed = solve_theta(_motion_constraints(E, q[0], A[0], kappa))
    zeta, B = _structure(E @ Theta, q[0], A[0], kappa, w_up, w_lo)
    if _cheirality_votes(zeta, B, segments_xy[0]) < 0:
        zeta, B = -zeta, -B
    if bas_relief:
        z_in_planes = np.array([0.0, 0.0, 1.0]) - A[0][:, 2:] * A[0]  # z projected off each A
        c = bas_relief_offset(D, _translational_flows(q[0], A[0], zeta, B, w_up, w_lo),
                              _translational_flows(q[0], A[0], np.ones_like(zeta), -z_in_planes,
                                                   w_up, w_lo), Psi)
        zeta, B = zeta + c, B - c * z_in_planes
    T, omega, scale = motion_from_flows(D, D_CH, vs, _translational_flows(
        q[0], A[0], zeta, B, w_up, w_lo), Psi)
    return (zeta * scale, B * scale, T, omega, sig, bool(has_rank_gap(sig) and theta_posed))


def factor_shift_matrix(D, Psi):
    """Steps 1--2 of 3.5 up to the constraints: ``H``, ``D_CH`` and its rank-3 factor.

    Parameters
    ----------
    D : (n_images - 1, N_tot) array
        Shift matrix (its columns weighted by the data weights).
    Psi : (N_tot, c) array
        Total rotational flows, same weights (c = 3; the 8 homography flows in section 4).

    Returns
    -------
    vs : list of 3 arrays
        The Householder vectors of ``H`` (:func:`householder_annihilator`).
    D_CH : (n_images - 1, N_tot - 3) array
        ``C^(-1/2) D H^T``.
    sig : (k,) array
        Singular values of ``D_CH``.
    E : (N_tot, 3 + c) array
        ``[H^T S^(3), Psi]``: eq. (10) reads ``Phi = E Theta`` with ``Theta = (U; Omega)``.
    """
    if D.ndim != 2 or Psi.ndim != 2 or Psi.shape[0] != D.shape[1]:
        raise ValueError(f"expected D (k, N) and Psi (N, c), got {D.shape} and {Psi.shape}")
    vs = householder_annihilator(Psi)
    D_CH = c_inverse_sqrt(len(D)) @ apply_H(vs, D.T).T
    _, sig, Vt = np.linalg.svd(D_CH, full_matrices=False)
    return vs, D_CH, sig, np.hstack([apply_Ht(vs, Vt[:3].T), Psi])


def solve_theta(constraints):
    """``Theta (6, 3)`` spanning the null space of ``constraints (k, 18)`` (columns ``theta_x,
    theta_y, theta_z``), and whether it is one-dimensional beyond round-off."""
    _, sig_c, Vt_c = np.linalg.svd(constraints, full_matrices=False)
    return Vt_c[-1].reshape(3, 6).T, bool(sig_c[-2] > 1e-9 * sig_c[0])


def has_rank_gap(sig):
    """Rank 3 with a clear gap in the singular values of ``D_CH``: coplanar centres leave
    ``sig[2] ~ sig[3]`` (from second-order terms and noise), a non-degenerate sequence has
    ``sig[2] >~ 10 sig[3]`` at 1 px noise."""
    return sig[2] > _RANK_GAP * sig[3] if len(sig) > 3 else sig[2] > 1e-9 * sig[0]


def motion_from_flows(D, D_CH, vs, Phi, Psi):
    """Steps 4--5 of 3.5: translations by least squares on ``D_CH ~ C^(-1/2) T Phi^T H^T``, then
    the residual rotations from ``D - T Phi^T ~ omega Psi^T``.

    Parameters
    ----------
    D : (n_images - 1, N_tot) array; D_CH : (n_images - 1, N_tot - 3) array; vs : ``H``
    Phi, Psi : (N_tot, 3), (N_tot, c) arrays
        Translational flows of the recovered structure, rotational (or homography) flows.

    Returns
    -------
    T : (n_images, 3) array
        Camera centres with ``T[0] = 0``, scaled to ``mean_i |T_i|^2 = 1``.
    omega : (n_images, c) array
        Residual rotation vectors (homography changes), ``omega[0] = 0``.
    scale : float
        The factor that multiplies the structure behind ``Phi`` into the same global scale.
    """
    HPhi = apply_H(vs, Phi)
    T_rows = c_sqrt(len(D)) @ D_CH @ HPhi @ np.linalg.inv(HPhi.T @ HPhi)
    omega = np.linalg.lstsq(Psi, (D - T_rows @ Phi.T).T, rcond=None)[0].T
    scale = float(np.sqrt(np.mean(np.sum(T_rows ** 2, -1))))
    return (np.vstack([np.zeros(3), T_rows / scale]),
            np.vstack([np.zeros(Psi.shape[1]), omega]), scale)


def noise_from_singular_values(sig, n_rows, n_cols):
    """Noise per coordinate from the singular values of ``D_CH`` (n_rows x n_cols) beyond rank 3.

    ``C^(-1/2)`` whitens the reference image's shared noise and ``H`` has orthonormal rows, so
    with noise ``sigma`` per coordinate the residual beyond rank 3 is ``sigma^2`` per remaining
    degree of freedom, ``(n_rows - 3) (n_cols - 3)``. NaN when there is none (4 images).
    """
    dof = (n_rows - 3) * (n_cols - 3)
    return float(np.sqrt(np.sum(sig[3:] ** 2) / dof)) if dof > 0 else float("nan")


def depths_and_residuals(R, T, points, endpoints, q, segments_xy):
    """Depths of the structure in every camera and its reprojection residuals.

    Parameters
    ----------
    R, T : (n_images, 3, 3), (n_images, 3) arrays
        ``p_in_cam_i = R[i] (p_in_ref - T[i])``.
    points : (n_points, 3) array; endpoints : (n_lines, 2, 3) array
        In the reference frame.
    q : (n_images, n_points, 2) array; segments_xy : (n_images, n_lines, 2, 2) array
        The calibrated observations.

    Returns
    -------
    depths : (n_images, n_points + 2 n_lines) array
        ``z`` of every point and segment endpoint in every camera.
    residuals : (k,) array
        Point reprojection errors (both coordinates) and the distances of the observed segment
        endpoints to the images of their 3D segments, calibrated units.
    """
    X = np.concatenate([points, endpoints.reshape(-1, 3)])
    p = np.einsum("fij,fpj->fpi", R, X[None] - T[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = p[..., :2] / p[..., 2:]
    m = len(points)
    r_points = (proj[:, :m] - q).ravel()
    ends = proj[:, m:].reshape(len(R), -1, 2, 2)
    lines = np.cross(homogeneous(ends[:, :, 0]), homogeneous(ends[:, :, 1]))  # (n, l, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_lines = (np.einsum("fli,feli->fel", lines, homogeneous(segments_xy).swapaxes(1, 2))
                   / np.linalg.norm(lines[..., :2], axis=-1)[:, None]).ravel()
    return p[..., 2], np.concatenate([r_points, r_lines])


def line_weights(segments_xy0):
    """Per-line weights ``(w_up, w_lo, mu)`` from the reference segments, in units of the point
    noise: the inverse noise of the upper and lower components of ``delta A`` and the weight of
    each line in eq. (1), for endpoint noise equal to the point noise ``sigma``.

    A segment of length ``l`` fixes its direction to ``sqrt(2) sigma / l``: that is the lower
    component's noise. The upper component is the line's distance from the image centre, known to
    ``sigma / sqrt(2)`` at the segment's midpoint and worse by the direction error times the
    distance ``s`` from the midpoint to the line's point nearest the image centre. (The paper's
    3.6 weights all upper components by one constant ~ 1/fov; per-line weights follow the same
    reasoning and lose less when segments are short or far off-centre.)

    Parameters
    ----------
    segments_xy0 : (n_lines, 2, 2) array
        Calibrated endpoints in the reference image.

    Returns
    -------
    w_up, w_lo, mu : (n_lines,) arrays
    """
    p1, p2 = segments_xy0[:, 0], segments_xy0[:, 1]
    length = np.linalg.norm(p2 - p1, axis=-1)
    d = (p2 - p1) / length[:, None]
    mid = 0.5 * (p1 + p2)
    s = np.abs(np.sum(mid * d, axis=-1))  # midpoint to the foot of the perpendicular from 0
    sigma_lo = np.sqrt(2) / length
    sigma_up = np.sqrt(0.5 + (s * sigma_lo) ** 2)
    return 1 / sigma_up, 1 / sigma_lo, 1 / sigma_lo ** 2


def D_cols(q, A):
    """Columns of the shift matrix ``D``: 2 per point, 2 per line."""
    return 2 * q.shape[1] + 2 * A.shape[1]


def _check_result(depths, rep, noise, kappa, T):
    """``(status, message)`` of a wrong finished reconstruction, ``behind_camera`` or
    ``inconsistent`` (see :class:`OliensisWermanResult`); None when it passes both checks."""
    sv = np.linalg.svd(T[1:], compute_uv=False)
    planar = (f"; the camera centres' third singular value is {sv[2] / sv[0]:.2g} of the first"
              " (coplanar centres, e.g. a turntable, defeat the method's rank-3 translations)")
    behind = int(np.sum(np.any(~(depths > 0), axis=0)))
    if behind:
        return "behind_camera", (f"{behind} of {depths.shape[1]} features (points, segment "
                                 "endpoints) lie behind a camera: mixed-sign depths, a wrong "
                                 "structure" + planar)
    limit = _REPROJECTION_LIMIT * noise if np.isfinite(noise) else np.inf
    if rep > max(limit, _REPROJECTION_FLOOR * kappa):
        return "inconsistent", (f"the result reprojects with RMS {rep:.3g} but the shift matrix "
                                f"shows noise {noise:.3g} (calibrated units): a wrong structure"
                                + planar)
    return None


def oliensis_werman(points_xy=None, segments_xy=None, *, line_weight=1.0,
                    line_rotation_weight=1.0, max_iterations=50, bas_relief=False):
    """Structure and motion from points and/or lines over a short perspective sequence.

    Parameters
    ----------
    points_xy : (n_images, n_points, 2) array, optional
        Calibrated image coordinates (``K^-1`` applied, focal length 1) of tracked points; image 0
        is the reference.
    segments_xy : (n_images, n_lines, 2, 2) array, optional
        Calibrated endpoints of tracked line segments (the endpoints need not correspond between
        images, only the lines).
    line_weight : float
        Multiplies ``w_L`` of 3.5 (the weight of the line shifts against the point shifts) as set
        by :func:`line_weights` from the segment lengths; 1 for endpoint noise equal to the point
        noise.
    line_rotation_weight : float
        Multiplies ``mu`` of eq. (1), likewise.
    max_iterations : int
        Passes of the basic algorithm (3.6); 1 gives the uncorrected first-order estimate.
    bas_relief : bool
        In every pass, recompute the component of the structure that the bas-relief ambiguity
        affects (the common offset of ``1/Q_z`` and ``-B_z``, end of 3.6) from the shift matrix
        with the rest of the structure fixed: :func:`bas_relief_offset`.

    Returns
    -------
    OliensisWermanResult
    """
    points_xy, segments_xy = _check_inputs(points_xy, segments_xy)
    if int(max_iterations) != max_iterations or max_iterations < 1:
        raise ValueError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    if not (line_weight > 0 and line_rotation_weight >= 0):
        raise ValueError("expected line_weight > 0 and line_rotation_weight >= 0, got "
                         f"{line_weight} and {line_rotation_weight}")
    n = points_xy.shape[0]
    q, A = points_xy, segment_normals(segments_xy)
    # fov proxy: RMS radius of the reference features (points and segment endpoints)
    radii = np.concatenate([np.linalg.norm(q[0], axis=-1),
                            np.linalg.norm(segments_xy[0].reshape(-1, 2), axis=-1)])
    kappa = float(np.sqrt(np.mean(radii ** 2)))
    w_up, w_lo, mu = line_weights(segments_xy[0])
    R = initial_rotations(q, A, mu * line_rotation_weight)
    zeta, B, T = np.zeros(q.shape[1]), np.zeros((A.shape[1], 3)), np.zeros((n, 3))
    status, message = "not_converged", f"still changing after {max_iterations} passes"
    for it in range(1, max_iterations + 1):
        zeta_new, B, T_new, omega, sig, well_posed = _basic_pass(
            q, A, segments_xy, R, zeta, B, T, kappa, w_up * line_weight, w_lo * line_weight,
            bas_relief)
        R = np.einsum("fij,fjk->fik", R, rodrigues(omega))
        change = max(np.abs(omega).max(), np.abs(T_new - T).max())
        zeta, T = zeta_new, T_new
        worst = max(np.abs(np.outer(zeta, T[:, 2])).max(initial=0.0),
                    np.abs(B @ T.T).max(initial=0.0))
        if worst >= _SMALL_MOTION_LIMIT:
            status, message = "diverged", (f"the small-motion assumption broke down: |T_z / Q_z| "
                                           f"or |B.T| reached {worst:.2f} (translations too "
                                           "large, or a line passing near a camera centre)")
            break
        if not well_posed:
            status, message = "degenerate", ("the shift matrix shows no rank-3 structure or U, "
                                             "Omega are not unique (camera centres coplanar, too "
                                             "few features, or noise as large as the signal)")
            break
        if change < _CONVERGED:
            status, message = "ok", f"converged after {it} passes"
            break
    points = q[0].reshape(-1, 2)
    with np.errstate(divide="ignore"):
        points = homogeneous(points) / zeta[:, None]
    A0 = A[0]
    line_dir = np.cross(A0, B)
    line_dir /= np.maximum(np.linalg.norm(line_dir, axis=-1, keepdims=True), 1e-300)
    # reference endpoints back-projected onto their lines: Q = z (p; 1) with B.Q = -1
    p = homogeneous(segments_xy[0])  # (n_lines, 2, 3)
    with np.errstate(divide="ignore"):
        endpoints = p * (-1 / np.einsum("lj,lej->le", B, p))[..., None]
    depths, residuals = depths_and_residuals(R, T, points, endpoints, q, segments_xy)
    rep = float(np.sqrt(np.mean(residuals ** 2)))
    noise = noise_from_singular_values(sig, n - 1, D_cols(q, A) - 3)
    if status in ("ok", "not_converged"):
        status, message = _check_result(depths, rep, noise, kappa, T) or (status, message)
    return OliensisWermanResult(status=status, message=message,
                                usable=(status in ("ok", "not_converged")),
                                reprojection_rms=rep, noise_rms=noise, R_cam_ref=R,
                                c_cam_in_ref=T, points=points, line_A=A0, line_B=B,
                                line_points=-B / np.sum(B * B, -1, keepdims=True),
                                line_directions=line_dir, segment_endpoints=endpoints,
                                iterations=it, singular_values=sig)
