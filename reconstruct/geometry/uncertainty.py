"""Standard deviations of reported quantities from an engine covariance (the delta method).

A reported quantity ``y(x)`` of the active parameters ``x`` (tangent coordinates) has the variance
``g^T C g`` with ``g = dy/dx`` and ``C`` the engine's :class:`reconstruct.engine.result.Covariance`
(whitened residuals of unit variance), times the square of the estimated noise. Used by the
calibration (calib.json's ``sigma``) and turntable SfM (scan.json's ``sigma``).

The yardstick of accuracy, :func:`rms_bound_after_similarity`, is the Cramér-Rao bound on the 3D
error after a similarity alignment, from the Fisher information at the truth (tests and benches).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from reconstruct.geometry import cameras
from reconstruct.geometry.model import TurntableModel, dense_jacobian
from reconstruct.geometry.problem import Params, block_slices
from reconstruct.geometry.rotations import tilt_deg_gradient

if TYPE_CHECKING:                     # the engine's Result is read, never built, here: no import upward
    from reconstruct.engine import Result


class Gradient:
    """Sparse gradients over the covariance rows, ``{(group, block, item, component): value}``.

    Parameters
    ----------
    covariance : Covariance of the active parameters (unit-variance whitened residuals).
    scale : float, the noise to scale by, in units of the whitening (e.g. ``sigma_hat``).
    """

    def __init__(self, covariance, scale: float):
        self.cov = covariance
        self.scale = scale
        self.rows = {tuple(e): i for i, e in enumerate(covariance.index)}

    def sigma(self, terms) -> float:
        """Standard deviation of the quantity with gradient ``terms``; inactive keys count 0 (a
        fixed quantity has 0), a non-finite gradient gives NaN."""
        g = np.zeros(len(self.rows))
        for key, value in terms.items():
            if key in self.rows:
                g[self.rows[key]] += value
        if not np.all(np.isfinite(g)):
            return float("nan")
        return float(np.sqrt(max(g @ self.cov.matrix @ g, 0.0)) * self.scale)


def norm_terms(component_terms: list, vector: np.ndarray) -> dict:
    """Gradient terms of ``|vector|`` from ``component_terms``, the terms of each of its
    ``(3,)`` components (chain rule: ``d|v| = v / |v| . dv``)."""
    out = {}
    for a, terms in enumerate(component_terms):
        for key, v in terms.items():
            out[key] = out.get(key, 0.0) + v * vector[a] / np.linalg.norm(vector)
    return out


def derived_sigmas(model: TurntableModel, params: Params, result: Result, scale: float | None = None) -> dict:
    """Standard deviation of every reported quantity from the covariance (delta method), scaled by
    the estimated noise: ``f_px, s, eta, cx, cy, dist (5), tilt_deg, distance, t (3), c (3),
    angles_deg``; with OpenCV's projection also ``fx``, ``fy`` and ``params`` (the camera model's,
    in COLMAP's order), ``dist`` as long as :meth:`TurntableModel.dist_coeffs` (``f_px`` is ``fx``) (turntable, per model frame; 0 for the gauge frame). Inactive quantities get 0.
    Empty without a covariance.

    Parameters
    ----------
    model, params : the solved model and its parameters (where ``result`` linearised).
    result : engine Result with ``covariance``.
    scale : the noise in units of the whitening; ``result.sigma_hat`` when None.
    """
    if result.covariance is None:
        return {}
    G = Gradient(result.covariance, result.sigma_hat if scale is None else scale)
    g = params.globals_
    sl = block_slices(model.global_blocks)
    out = {}
    one = lambda block, comp=0, item=0, group="global": (group, block, item, comp)
    if model.projection == "opencv":
        # one size-1 block per camera-model parameter; each general coefficient is the parameter
        # that feeds it (f feeds fx and fy, k feeds k1), so its gradient is that parameter's
        names = model.camera_param_names
        S = cameras.selection(model.camera_model, model.square_pixels)
        full = {c: G.sigma({one(names[j]): 1.0 for j in np.flatnonzero(S[i])})
                for i, c in enumerate(cameras.FULL)}
        out["params"] = [full[{"f": "fx", "k": "k1"}.get(n, n)]
                         for n in cameras.CAMERA_MODELS[model.camera_model]]
        f, tz = model.f_px(params), g[sl["t"]][2]
        fx_name = "f" if "f" in names else "fx"
        out.update(f_px=full["fx"], fx=full["fx"], fy=full["fy"],
                   s=G.sigma({one(fx_name): 1.0 / tz, one("t", 2): -f / tz ** 2}),
                   eta=G.sigma({one("t", 2): -1.0 / tz ** 2}), cx=full["cx"], cy=full["cy"],
                   dist=[full[c] for c in cameras.OPENCV_DIST[:len(model.dist_coeffs(params))]])
        t_terms = [{one("t", a): 1.0} for a in range(3)]
    elif model.projection == "p1":
        f, t_vec = g[sl["f"]][0], g[sl["t"]]
        out["f_px"] = G.sigma({one("f"): 1.0})
        tz = t_vec[2]
        out["s"] = G.sigma({one("f"): 1.0 / tz, one("t", 2): -f / tz ** 2})
        out["eta"] = G.sigma({one("t", 2): -1.0 / tz ** 2})
        t_terms = [{one("t", a): 1.0} for a in range(3)]
    else:
        s, eta = g[sl["s"]][0], g[sl["eta"]][0]
        out["f_px"] = G.sigma({one("s"): 1.0 / eta, one("eta"): -s / eta ** 2})
        out["s"] = G.sigma({one("s"): 1.0})
        out["eta"] = G.sigma({one("eta"): 1.0})
        t_terms = [{one("t_xy", 0): 1.0}, {one("t_xy", 1): 1.0}, {one("eta"): -1.0 / eta ** 2}]
    if model.projection != "opencv":
        out["cx"] = G.sigma({one("pp", 0): 1.0})
        out["cy"] = G.sigma({one("pp", 1): 1.0})
        out["dist"] = [G.sigma({one("k", 0): 1.0}), G.sigma({one("k", 1): 1.0}), 0.0, 0.0, 0.0]
    out["c"] = [G.sigma({one("c", a): 1.0}) for a in range(3)]
    if model.motion == "turntable":
        t_cam = model.t_cam_table(params)
        out["tilt_deg"] = G.sigma({one("q_cam_table", a): v
                                   for a, v in enumerate(tilt_deg_gradient(g[sl["q_cam_table"]]))})
        out["angles_deg"] = [G.sigma({one("theta", 0, j, "frame"): np.degrees(1.0)})
                             for j in range(model.n_frames)]
    else:
        # frame 0's pose stands for the camera: t = t_j[0] + (global t or (0, 0, 1/eta))
        fs = block_slices(model.frame_blocks)
        t_cam = params.frames[0, fs["t_j"]] + model.t_cam_table(params)
        t_terms = [{one("t_j", a, 0, "frame"): 1.0} for a in range(3)]
        if model.projection == "p2":
            t_terms[2][one("eta")] = -1.0 / g[sl["eta"]][0] ** 2
        out["tilt_deg"] = G.sigma({one("q_j", a, 0, "frame"): v for a, v in
                                   enumerate(tilt_deg_gradient(params.frames[0, fs["q_j"]]))})
    out["t"] = [G.sigma(terms) for terms in t_terms]
    out["distance"] = G.sigma(norm_terms(t_terms, t_cam))
    return out


def angle_about_axis_gradient_deg(rotvec: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Derivative of ``degrees(axis . rotvec(R))`` with respect to the Ceres quaternion tangent step
    of ``R`` (``R' = Exp(2 d) R``, :func:`reconstruct.geometry.rotations.quat_plus`), ``(n, 3)``.

    ``rotvec(Exp(e) R) = phi + J_l^{-1}(phi) e`` to first order, with the inverse left Jacobian
    ``J_l^{-1}(phi) = I - [phi]x / 2 + (1 / a^2 - (1 + cos a) / (2 a sin a)) [phi]x^2``, ``a = |phi|``.

    Parameters
    ----------
    rotvec : (n, 3) rotation vectors ``phi`` of the rotations, radians, ``|phi| < pi``.
    axis : (3,) unit axis.
    """
    phi = np.asarray(rotvec, float)
    a = np.linalg.norm(phi, axis=1)
    small = a < 1e-6
    a_safe = np.where(small, 1.0, a)
    # the [phi]x^2 coefficient tends to 1/12 at a = 0
    coef = np.where(small, 1.0 / 12.0, 1.0 / a_safe ** 2 - (1.0 + np.cos(a_safe)) / (2.0 * a_safe * np.sin(a_safe)))
    # as rows: axis^T [phi]x = (axis x phi)^T and axis^T [phi]x^2 = ((axis x phi) x phi)^T
    a_x_phi = np.cross(axis, phi)
    row = axis - 0.5 * a_x_phi + coef[:, None] * np.cross(a_x_phi, phi)
    return np.degrees(2.0 * row)


# -- the Cramér-Rao yardstick of a reconstruction --------------------------------------------------------

def similarity_basis(points_xyz: np.ndarray) -> np.ndarray:
    """``(3n, 7)`` first-order motions of the points ``points_xyz (n, 3)`` under a similarity:
    3 shifts, 3 rotations about the centroid, 1 scale about the centroid."""
    centred = points_xyz - points_xyz.mean(0)
    cols = [np.tile(e, len(points_xyz)) for e in np.eye(3)]
    cols += [np.cross(e, centred).ravel() for e in np.eye(3)]
    cols.append(centred.ravel())
    return np.stack(cols, axis=1)


def rms_bound_after_similarity(model: TurntableModel, params_true: Params, noise_px: float) -> float:
    """Cramér-Rao bound on the 3D RMS point error after the best similarity alignment (first order).

    The Fisher information of ``model``'s active parameters at the truth ``params_true`` (the
    whitened Jacobian, rescaled from the model's stated sigma to the true Gaussian ``noise_px``) is
    inverted (pseudo-inverse: any gauge left free costs nothing) and the point block's covariance is
    projected onto the motions no similarity makes: what remains after the least-squares similarity
    fit of the estimate to the truth is gauge-invariant, so the bound does not depend on which
    parameters fix the gauge. Returns ``sqrt(E |Q dP|^2 / n)`` over the ``n`` points.

    Parameters
    ----------
    model : TurntableModel with the solve's observations, masks and whitening (isotropic points).
    params_true : Params, the truth in the model's parametrisation.
    noise_px : float, the standard deviation of the true noise per image coordinate, pixels.
    """
    J = dense_jacobian(model, params_true)
    sigma_model = 1.0 / model.sqrt_info[0, 0, 0]
    info = J.T @ J * (sigma_model / max(noise_px, 1e-12)) ** 2
    cov = np.linalg.pinv(info, rcond=1e-12, hermitian=True)
    n = model.n_points
    active = model.point_active.ravel()
    k = int(active.sum())
    cov_points = np.zeros((3 * n, 3 * n))
    cov_points[np.ix_(active, active)] = cov[:k, :k]
    B = similarity_basis(params_true.points)
    Q = np.eye(3 * n) - B @ np.linalg.pinv(B)
    return float(np.sqrt(max(np.trace(Q @ cov_points @ Q), 0.0) / n))
