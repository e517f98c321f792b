"""Oliensis & Werman (2000), section 3.4: the factorisation driven by image intensities.

Every textured pixel ``p_n`` of the reference image 0 is a feature with one unknown, its inverse
depth ``1/Z_n``. Brightness constancy (eq. 7) turns the unknown image shift ``d_n^i`` of its 3D
point into one scalar measurement per image, ``-Delta I_n^i = grad I_n . d_n^i``, and the
first-order shift ``d = (1/Z) (p T_z - [T]_2) + sum_a omega_a r^(a)(p)`` makes the matrix of these
measurements ``T Phi_I^T + omega Psi_I^T`` (eq. 8) with

    Phi_I = (1/Z) (-I_x, -I_y, grad I . p),   Psi_I = (grad I . r^(1), grad I . r^(2), grad I . r^(3)).

The same steps as for points and lines follow (section 3.5: ``H`` annihilating ``Psi_I``,
``C^(-1/2)``, rank-3 SVD, ``U`` and ``Omega``, structure, translations, rotations; the shared code
is in :mod:`.oliensis_werman`). Each row of ``Phi_I`` is parallel to the known
``g_n = (-I_x, -I_y, grad I . p)``: that gives two linear constraints per pixel on ``U, Omega``
and then ``1/Z_n = Phi_n . g_n / |g_n|^2``.

Iteration (3.6, "correct for the small motion assumptions" and "reduce the size of the
displacements by warping"): each pass warps every image to the reference with the current
estimate ``theta = (T, R, 1/Z)``, sampling ``I^i`` at the exactly predicted position
``p + d(theta)``, and factorises the measurement ``grad I . d_lin(theta) - (I^i(p + d(theta)) -
I^0(p))``, an estimate of ``grad I . d_lin(theta_true)`` whose error is of second order in the
*remaining* shift. At a fixed point the warped images match the reference, so its accuracy is set
by the images (interpolation, noise), not by the first-order model or the derivative filter.

Not done: coarse-to-fine pyramids (starting from images smoothed by 4--8 px did not extend the
usable motion on the test sphere: the first pass is limited by the gradient consistency test, see
docs/factorization.md), and lines in the joint shift matrix (tracked points can be given:
``points_xy``, rows ``[S, w_I Delta]`` as in 3.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation

from reconstruct.scan.factorization.oliensis_werman import (_motion_constraints, _rotational_flows,
                                                       _shift_matrix, _structure,
                                                       _translational_flows,
                                                       factor_shift_matrix, has_rank_gap,
                                                       homogeneous, motion_from_flows,
                                                       noise_from_singular_values,
                                                       point_rotational_flows, rodrigues,
                                                       solve_theta)

# Relative change of translations and rotations (radians) below which the warping iteration has
# converged: the fixed point is limited by interpolation and smoothing (~1e-4 of the motion,
# noise-free tests), so a tighter tolerance only adds passes
_CONVERGED = 1e-7

# A pixel is used while its spatial gradient in every warped image agrees with the reference
# image's to within this fraction of the reference gradient's magnitude (the paper's test that
# the small-motion assumption holds at a site); on the test sphere 1.0 lets the first (unwarped)
# pass start with largest shifts of up to ~22 px (with 0.5: ~12 px; it failed at 14), and keeps
# nearly all pixels once the warp is right
_GRADIENT_CONSISTENCY = 1.0

# |T_z / Z| at which the correction of the small-motion assumption breaks down (as for points)
_SMALL_MOTION_LIMIT = 0.9

# Largest accepted ratio of photometric_rms to noise_rms: correct noise-free sphere sequences
# leave 3.5-4.5 (interpolation and smoothing residuals against a tiny noise estimate), noisy ones
# 1.3-1.4; the wrong structures reached with coplanar camera centres 18-37
_PHOTOMETRIC_LIMIT = 10.0

# Border, in pixels, that a warped sample must keep from the image edge (the cubic spline's
# support)
_BORDER_PX = 2.0


@dataclass
class DirectResult:
    """Motion and inverse depths from intensities, in the reference camera's frame.

    Attributes
    ----------
    status : str
        ``"ok"``; ``"not_converged"`` (still changing after ``max_iterations`` passes);
        ``"degenerate"`` (the measurement matrix shows no rank-3 structure or ``U, Omega`` are not
        unique: camera centres in one plane, too little texture, or noise as large as the signal);
        ``"diverged"`` (the small-motion correction broke down, ``|T_z / Z|`` reached 0.9, or
        fewer than ``min_pixels`` pixels stayed consistent); ``"inconsistent"`` (the images
        warped by the result differ from the reference by more than 10x the noise that the
        singular values show: a wrong structure, as with coplanar camera centres without noise).
    message : str
    usable : bool
        ``status in ("ok", "not_converged")``.
    R_cam_ref : (n_images, 3, 3) array
        ``p_in_cam_i = R_cam_ref[i] @ (p_in_ref - c_cam_in_ref[i])``; ``R_cam_ref[0] = I``.
    c_cam_in_ref : (n_images, 3) array
        Camera centres; ``c_cam_in_ref[0] = 0``, scale ``mean_i |T_i|^2 = 1`` over ``i >= 1``.
    pixels_uv : (n_pixels, 2) array
        Reference-image pixel positions (column, row) used in the last pass.
    inverse_depth : (n_pixels,) array
        ``1/Z`` at those pixels, in the scale of ``c_cam_in_ref``.
    points : (n_points, 3) array
        The tracked points in the reference frame, same scale (empty without ``points_xy``).
    iterations : int
    singular_values : (k,) array
        Of ``D_CH`` in the last pass.
    noise_rms : float
        Noise of the shift rows, from the singular values beyond rank 3 (intensity units times
        ``intensity_weight``, as the point rows' calibrated units; NaN with 4 images).
    photometric_rms : float
        RMS of ``I^i(p + d) - I^0(p)`` over images 1.. and the consistent pixels, with the shifts
        ``d`` of the result (intensity units).
    """

    status: str
    message: str
    usable: bool
    R_cam_ref: np.ndarray
    c_cam_in_ref: np.ndarray
    pixels_uv: np.ndarray
    inverse_depth: np.ndarray
    points: np.ndarray
    iterations: int
    singular_values: np.ndarray
    noise_rms: float
    photometric_rms: float


def calibrated_gradients(I_u, I_v, K):
    """Image gradients with respect to calibrated coordinates ``(x, y)`` from pixel gradients.

    ``u = f_x x + s y + c_x``, ``v = f_y y + c_y``, so ``I_x = f_x I_u``,
    ``I_y = s I_u + f_y I_v``.

    Parameters
    ----------
    I_u, I_v : (n,) arrays
        Derivatives along columns and rows, intensity per pixel.
    K : (3, 3) array

    Returns
    -------
    (n, 2) array
    """
    return np.stack([K[0, 0] * I_u, K[0, 1] * I_u + K[1, 1] * I_v], -1)


def intensity_flows(p, grad):
    """The directions ``g (n, 3)`` with ``Phi_I = (1/Z) g`` and the rotational flows
    ``Psi_I (n, 3)`` of eq. (8) at calibrated pixel positions ``p (n, 2)`` with calibrated
    gradients ``grad (n, 2)``."""
    g = np.stack([-grad[:, 0], -grad[:, 1], np.sum(grad * p, -1)], -1)
    r = point_rotational_flows(p)  # (3, n, 2)
    return g, np.einsum("anj,nj->na", r, grad)


def linear_shifts(p, zeta, T, omega):
    """First-order shifts ``d_lin (n_images, n, 2)``: ``zeta (p T_z - [T]_2) + sum omega_a r^(a)``.
    """
    r = point_rotational_flows(p)
    trans = zeta[None, :, None] * (p[None] * T[:, None, 2:] - T[:, None, :2])
    return trans + np.einsum("fa,anj->fnj", omega, r)


def exact_positions(p, zeta, T, R):
    """Calibrated images ``(n_images, n, 2)`` of the points ``(p; 1) / zeta`` in every camera."""
    X = homogeneous(p) / zeta[:, None]
    P = np.einsum("fij,fnj->fni", R, X[None] - T[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        return P[..., :2] / P[..., 2:]


def _intensity_constraints(E, g, kappa):
    """Two rows per pixel on ``Theta (18)``: ``Phi_n = E_n Theta`` (z scaled by ``1/kappa``) is
    orthogonal to two unit vectors perpendicular to ``g_n``."""
    P1 = np.stack([g[:, 1], -g[:, 0], np.zeros(len(g))], -1)
    P1 /= np.linalg.norm(P1, axis=1, keepdims=True)
    P2 = np.cross(g, P1)
    P2 /= np.linalg.norm(P2, axis=1, keepdims=True)
    return np.vstack([np.hstack([P[:, :1] * E, P[:, 1:2] * E, kappa * P[:, 2:] * E])
                      for P in (P1, P2)])


def _check_inputs(images, K, mask):
    images = np.asarray(images, float)
    if images.ndim != 3:
        raise ValueError(f"expected images of shape (n_images, height, width), got {images.shape}")
    if images.shape[0] < 4:
        raise ValueError(f"expected n_images >= 4 (three camera centres besides the reference, "
                         f"not coplanar), got {images.shape[0]}")
    if not np.all(np.isfinite(images)):
        raise ValueError("images contain NaN or inf")
    K = np.asarray(K, float)
    if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0 or np.any(K[[1, 2, 2], [0, 0, 1]] != 0):
        raise ValueError("expected K of shape (3, 3), upper triangular with positive focal "
                         f"lengths, got {K.tolist() if K.size <= 9 else K.shape}")
    if mask is None:
        mask = np.ones(images.shape[1:], bool)
    mask = np.asarray(mask, bool)
    if mask.shape != images.shape[1:]:
        raise ValueError(f"expected mask of shape {images.shape[1:]}, got {mask.shape}")
    return images, K, mask


def _level(images, mask, K, smoothing_px, gradient_fraction):
    """The smoothed images' spline coefficients and pixel gradients, and the reference pixels
    used (largest gradients inside the mask)."""
    n, height, width = images.shape
    if smoothing_px > 0:
        images = np.stack([ndimage.gaussian_filter(im, smoothing_px) for im in images])
    grads = np.stack([np.gradient(im) for im in images])  # (n, 2: v, u, h, w)
    magnitude = np.hypot(grads[0, 0], grads[0, 1])
    # the smoothing mixes in the mirrored border over ~3 standard deviations
    border_px = _BORDER_PX + 3 * smoothing_px
    b = int(np.ceil(border_px))
    inside = mask.copy()
    inside[:b], inside[-b:], inside[:, :b], inside[:, -b:] = False, False, False, False
    if inside.sum() == 0:
        raise ValueError("the mask leaves no pixel away from the image border")
    threshold = np.quantile(magnitude[inside], 1 - gradient_fraction)
    rows, cols = np.nonzero(inside & (magnitude >= threshold) & (magnitude > 0))
    uv = np.stack([cols, rows], -1).astype(float)
    return dict(coeffs=[ndimage.spline_filter(im, order=3) for im in images], grads=grads,
                uv=uv, p=np.linalg.solve(K, homogeneous(uv).T).T[:, :2],
                grad=calibrated_gradients(grads[0, 1][rows, cols], grads[0, 0][rows, cols], K),
                g_ref=grads[0][:, rows, cols], magnitude=magnitude[rows, cols],
                ref=images[0][rows, cols], border_px=border_px, size=(height, width))


def _warp(level, K, zeta, T, R):
    """Every image sampled at the predicted positions of the level's pixels, and which pixels are
    usable (inside the images, spatial gradients consistent with the reference's)."""
    height, width = level["size"]
    b = level["border_px"]
    uv_pred = np.einsum("ij,fnj->fni", K, homogeneous(exact_positions(level["p"], zeta, T,
                                                                      R)))[..., :2]
    ok = np.all(np.isfinite(uv_pred), axis=(0, 2))
    ok &= np.all((uv_pred[..., 0] >= b) & (uv_pred[..., 0] <= width - 1 - b)
                 & (uv_pred[..., 1] >= b) & (uv_pred[..., 1] <= height - 1 - b), axis=0)
    coords = np.where(ok[None, :, None], uv_pred, level["uv"][None])[..., ::-1]
    warped = np.stack([ndimage.map_coordinates(c, xy.T, order=3, prefilter=False)
                       for c, xy in zip(level["coeffs"], coords)])
    g_warp = np.stack([[ndimage.map_coordinates(gv, xy.T, order=1) for gv in gs]
                       for gs, xy in zip(level["grads"], coords)])  # (n, 2, n_px)
    consistent = np.all(np.linalg.norm(g_warp - level["g_ref"][None], axis=1)
                        <= _GRADIENT_CONSISTENCY * level["magnitude"][None], axis=0)
    return warped, ok & consistent


def _point_rows(q, zeta_pts, T, R):
    """Shift rows of tracked points in the intensities' form: rotation-compensated and
    translation-corrected as in :mod:`.oliensis_werman`, plus the first-order flow of the current
    rotations (the intensity rows measure the whole first-order rotation); ``(n - 1, 2 m)`` and
    their rotational flows ``(2 m, 3)``."""
    n = len(q)
    no_lines, no_w = np.zeros((n, 0, 3)), np.zeros(0)
    Psi = _rotational_flows(q[0], no_lines[0], no_w, no_w)
    S = _shift_matrix(q, no_lines, R, zeta_pts, np.zeros((0, 3)), T, no_w, no_w)
    return S + Rotation.from_matrix(R[1:]).as_rotvec() @ Psi.T, Psi


def _direct_pass(level, keep, warped, zeta, T, R, kappa, q, zeta_pts, w_I):
    """One factorisation of the warped intensity differences at the pixels ``keep`` (weight
    ``w_I``) and of the tracked points ``q (n, m, 2)`` (m may be 0): new ``zeta`` (at those
    pixels), points' ``zeta_pts``, ``T``, rotation vectors, singular values, well-posedness."""
    p, grad = level["p"][keep], level["grad"][keep]
    g, Psi_I = intensity_flows(p, grad)
    d_lin = linear_shifts(p, zeta[keep], T, Rotation.from_matrix(R).as_rotvec())
    m = np.sum(grad[None] * d_lin, -1) - (warped[:, keep] - level["ref"][keep][None])
    D_pts, Psi_pts = _point_rows(q, zeta_pts, T, R)
    D, Psi = np.hstack([D_pts, w_I * m[1:]]), np.vstack([Psi_pts, w_I * Psi_I])
    vs, D_CH, sig, E = factor_shift_matrix(D, Psi)
    k = 2 * q.shape[1]
    no_lines = np.zeros((0, 3))
    Theta, theta_posed = solve_theta(np.vstack([_motion_constraints(E[:k], q[0], no_lines, kappa),
                                                _intensity_constraints(E[k:], g, kappa)]))
    Phi_hat = E @ Theta
    zeta_pts = _structure(Phi_hat[:k], q[0], no_lines, kappa, np.zeros(0), np.zeros(0))[0]
    Phi = Phi_hat[k:] * np.array([1.0, 1.0, kappa])
    zeta_k = np.sum(Phi * g, -1) / (w_I * np.sum(g * g, -1))
    if np.sum(zeta_k > 0) + np.sum(zeta_pts > 0) < np.sum(zeta_k < 0) + np.sum(zeta_pts < 0):
        zeta_k, zeta_pts = -zeta_k, -zeta_pts
    Phi_all = np.vstack([_translational_flows(q[0], no_lines, zeta_pts, no_lines, np.zeros(0),
                                              np.zeros(0)), w_I * zeta_k[:, None] * g])
    T_new, omega_new, scale = motion_from_flows(D, D_CH, vs, Phi_all, Psi)
    return (zeta_k * scale, zeta_pts * scale, T_new, omega_new, sig,
            bool(has_rank_gap(sig) and theta_posed))


def oliensis_werman_direct(images, K, *, points_xy=None, intensity_weight=1.0, mask=None,
                           smoothing_px=1.0, gradient_fraction=0.5, min_pixels=200,
                           max_iterations=30):
    """Structure and motion from the intensities (and tracked points) of a short sequence with
    small motion.

    Parameters
    ----------
    images : (n_images, height, width) array
        Grey-level images; image 0 is the reference. Brightness constancy is assumed.
    K : (3, 3) array
        Camera matrix (pixels), the same for all images.
    points_xy : (n_images, n_points, 2) array, optional
        Calibrated coordinates (``K^-1`` applied) of tracked points, factorised together with
        the intensities (section 3.5's ``D = [S, w_I Delta]``).
    intensity_weight : float
        ``w_I``, the weight of the intensity rows against the point rows: the point noise
        (calibrated units) over the intensity noise, for equal weight per unit of noise.
    mask : (height, width) bool array, optional
        Reference pixels that may be used (e.g. the object); all by default.
    smoothing_px : float
        Standard deviation of the Gaussian applied to every image before differentiating and
        warping (0: none).
    gradient_fraction : float
        The fraction of the mask's pixels used: those of largest reference gradient.
    min_pixels : int
        Fewer consistent pixels than this end the iteration (``diverged``).
    max_iterations : int
        Warping passes; 1 gives the first-order estimate from the unwarped differences.

    Returns
    -------
    DirectResult
    """
    images, K, mask = _check_inputs(images, K, mask)
    n = len(images)
    q = np.zeros((n, 0, 2)) if points_xy is None else np.asarray(points_xy, float)
    if q.ndim != 3 or q.shape[0] != n or q.shape[2] != 2:
        raise ValueError(f"expected points_xy of shape ({n}, n_points, 2), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("points_xy contain NaN or inf (missing data is not supported)")
    if not intensity_weight > 0:
        raise ValueError(f"intensity_weight must be > 0, got {intensity_weight}")
    if not 0 < gradient_fraction <= 1:
        raise ValueError(f"gradient_fraction must be in (0, 1], got {gradient_fraction}")
    if int(max_iterations) != max_iterations or max_iterations < 1:
        raise ValueError(f"max_iterations must be a positive integer, got {max_iterations!r}")
    if not smoothing_px >= 0:
        raise ValueError(f"smoothing_px must be >= 0, got {smoothing_px}")
    level = _level(images, mask, K, smoothing_px, gradient_fraction)
    kappa = float(np.sqrt(np.mean(np.sum(level["p"] ** 2, -1))))
    T, R = np.zeros((n, 3)), np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    zeta, zeta_pts = np.ones(len(level["p"])), np.zeros(q.shape[1])
    sig, noise, well_posed = np.zeros(0), float("nan"), False
    status, message = "not_converged", f"still changing after {max_iterations} passes"
    for it in range(1, max_iterations + 1):
        warped, keep = _warp(level, K, zeta, T, R)
        if keep.sum() < min_pixels:
            status, message = "diverged", (f"only {keep.sum()} pixels stay consistent with the "
                                           "small-motion assumption (motion too large for the "
                                           "texture, or a wrong estimate)")
            break
        zeta_k, zeta_pts, T_new, omega_new, sig, well_posed = _direct_pass(
            level, keep, warped, zeta, T, R, kappa, q, zeta_pts, intensity_weight)
        noise = noise_from_singular_values(sig, n - 1, int(keep.sum()) + 2 * q.shape[1] - 3)
        change = max(np.abs(T_new - T).max(),
                     np.abs(omega_new - Rotation.from_matrix(R).as_rotvec()).max())
        # pixels dropped in this pass keep their last inverse depth, in the new scale
        zeta = zeta * np.median(zeta_k / zeta[keep])
        zeta[keep] = zeta_k
        T, R = T_new, rodrigues(omega_new)
        worst = np.abs(np.outer(np.concatenate([zeta_k, zeta_pts]), T[:, 2])).max()
        if worst >= _SMALL_MOTION_LIMIT:
            status, message = "diverged", ("the small-motion assumption broke down: |T_z / Z| "
                                           f"reached {worst:.2f}")
            break
        if change < _CONVERGED:
            status, message = "ok", f"converged after {it} passes"
            break
    warped, keep_final = _warp(level, K, zeta, T, R)
    residual = warped[:, keep_final] - level["ref"][keep_final][None]
    photometric_rms = float(np.sqrt(np.mean(residual[1:] ** 2))) if keep_final.any() else np.nan
    # the rank gap is judged on the last pass only: the first passes' differences are far from
    # the first-order model (second-order terms of the intensity, a few % of the signal, compete
    # with the weak T_z component), the warping removes that
    if status in ("ok", "not_converged") and not well_posed:
        status, message = "degenerate", ("the warped intensity differences show no rank-3 "
                                         "structure or U, Omega are not unique (camera centres "
                                         "coplanar, too little texture, or noise as large as "
                                         "the signal)")
    elif (status in ("ok", "not_converged")
          and intensity_weight * photometric_rms > _PHOTOMETRIC_LIMIT * noise):
        status, message = "inconsistent", (f"the warped images differ from the reference by RMS "
                                           f"{photometric_rms:.3g} but the differences show noise "
                                           f"{noise:.3g}: a wrong structure (camera centres "
                                           "coplanar?)")
    return DirectResult(status=status, message=message,
                        usable=status in ("ok", "not_converged"), R_cam_ref=R, c_cam_in_ref=T,
                        pixels_uv=level["uv"][keep], inverse_depth=zeta[keep],
                        points=homogeneous(q[0]) / zeta_pts[:, None], iterations=it,
                        singular_values=sig, noise_rms=noise, photometric_rms=photometric_rms)


def errors_against_truth(result, T_true, R_true, zeta_true) -> dict:
    """Errors of a direct result against a simulated truth, with the global scale fixed on the
    translations.

    Parameters
    ----------
    result : the :func:`oliensis_werman_direct` result.
    T_true : (n_images, 3) true camera centres in the reference frame (image 0 at the origin).
    R_true : (n_images, 3, 3) true rotations, reference to camera.
    zeta_true : (h, w) true inverse depth map of the reference image.

    Returns
    -------
    dict with ``T`` (mean fractional translation error), ``R_deg`` (mean rotation error, degrees)
    and ``Z`` (median fractional depth error over the used pixels).
    """
    T, Th = np.asarray(T_true, float)[1:], result.c_cam_in_ref[1:]
    s = np.sum(Th * T) / np.sum(Th * Th)
    dR = np.einsum("fji,fjk->fik", result.R_cam_ref[1:], np.asarray(R_true, float)[1:])
    uv = result.pixels_uv.astype(int)
    Z_true = 1 / np.asarray(zeta_true, float)[uv[:, 1], uv[:, 0]]
    return {"T": float(np.mean(np.linalg.norm(s * Th - T, axis=1) / np.linalg.norm(T, axis=1))),
            "R_deg": float(np.degrees(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec(), axis=1)).mean()),
            "Z": float(np.median(np.abs(s / result.inverse_depth - Z_true) / Z_true))}
