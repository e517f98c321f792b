"""How well a scan is determined: the noise its residuals show, the covariance at the solution, the points'
standard deviation and a standard deviation of every reported quantity (``scan.json`` ``sigma``)."""

from __future__ import annotations

import numpy as np

from reconstruct.engine import Result, SolveOptions, solve
from reconstruct.engine.api import robust_sigma
from reconstruct.engine.layout import Layout
from reconstruct.geometry.model import TurntableModel
from reconstruct.geometry.problem import Params
from reconstruct.geometry.uncertainty import Gradient, angle_about_axis_gradient_deg, derived_sigmas
from reconstruct.scan.result import _rotvecs, mean_axis


def residual_sigma(model: TurntableModel, params: Params, rejected: np.ndarray) -> float:
    """The noise the residuals show, in units of the stated one: :func:`robust_sigma` of the
    whitened residual norms of the observations not ``rejected (N,)`` (median-based, so outliers a
    robust loss kept do not inflate it)."""
    r = model.evaluate(params, jacobians=False).residuals[~rejected]
    return robust_sigma(np.sqrt(np.einsum("nk,nk->n", r, r)), model.residual_dim)


def fitted_noise(model: TurntableModel, params: Params, rejected: np.ndarray) -> float:
    """The noise behind the residuals, in units of the stated one: :func:`residual_sigma` times
    ``sqrt(k N / (k N - n_active))`` over the ``N`` observations not ``rejected (N_model,)`` (fitted
    residuals are smaller than the noise by that factor, the degrees of freedom the engine's
    ``sigma_hat`` counts); NaN without redundancy."""
    n_residuals = model.residual_dim * int(np.sum(~rejected))
    dof = n_residuals - Layout(model).n_active
    if dof <= 0:
        return float("nan")
    return residual_sigma(model, params, rejected) * float(np.sqrt(n_residuals / dof))


def covariance_solve(model: TurntableModel, params: Params, solver: str) -> Result:
    """The engine Result at ``params`` with the covariance of ``model``'s active parameters
    (``covariance`` None and ``message`` saying why when the normal equations are singular).

    The information is that of every observation of ``model``, the rejected ones too: they are few,
    and without them a point could lose all its observations and with it the gauge it carries. The
    engine computes the covariance after one LM iteration damped to a step of nothing
    (``initial_trust_radius`` 1e-30), i.e. at ``params``.
    """
    return solve(model, params, SolveOptions(solver=solver, max_iterations=1, initial_trust_radius=1e-30,
                                             reject_sigma=None, compute_covariance=True))


def point_sigma_median(result: Result, sigma: float) -> float:
    """Median over the points of ``sqrt(trace C_i)``, ``C_i`` the marginal covariance of point ``i``
    in ``result`` (:func:`covariance_solve`), in scene units, at the noise the residuals show (the
    covariance for the stated noise times ``sigma``, :func:`fitted_noise`). ``inf`` without a
    covariance (an undetermined structure)."""
    if not result.usable or result.covariance is None:
        return float("inf")
    trace = np.trace(result.covariance.points, axis1=1, axis2=2)
    return float(np.sqrt(np.median(trace)) * sigma)


#: why a quantity of turntable SfM with the camera estimated has no standard deviation: its value
#: is set by the gauge (:func:`reconstruct.geometry.model.recommended_masks` holds point 0 and ``c``), not
#: by the data, so a sigma of it would measure the gauge's choice
CAMERA_GAUGE_REASONS = {
    "distance": "the overall scale is a gauge (the points, c and t scaled together, s and eta "
                "inversely, leave every image unchanged) and so is a shift along the axis; the "
                "value is in the unit that point 0 fixes",
    "t_cam_table": "scale and shift along the axis are gauges (see distance)",
    "c": "the object origin is a gauge: c is held at its start, not estimated",
}


def gauge_reasons(model: TurntableModel) -> dict:
    """``{quantity: why}`` for scan.json quantities whose value is a gauge choice of ``model``'s
    masks: :data:`CAMERA_GAUGE_REASONS` for turntable motion with the camera pose estimated (any of
    ``t``/``t_xy``, ``eta`` active), else none (a known camera fixes the scale; free motion holds
    frame 0 at the given camera, whose ``t_cam_table``, ``distance`` and ``c`` are then fixed, 0)."""
    if model.motion != "turntable":
        return {}
    names = ("t_xy", "eta") if model.projection == "p2" else ("t",)
    pose = any(model.global_active[model.block(b)[1]].any() for b in names)
    return dict(CAMERA_GAUGE_REASONS) if pose else {}


def scan_sigmas(model: TurntableModel, params: Params, result: Result, sigma: float) -> dict | None:
    """Standard deviations of scan.json's quantities from ``result``'s covariance at the noise
    ``sigma`` (:func:`fitted_noise`), by the delta method (:func:`reconstruct.geometry.uncertainty.
    derived_sigmas`); 0 where a quantity is fixed (the gauge frame's angle, a known camera's globals),
    None for a quantity the gauge sets (:func:`gauge_reasons`) and without a covariance.

    Returns
    -------
    dict: ``angles_deg (n_frames,)`` per model frame (free motion: of the angle about the mean axis,
    :meth:`ScanResult.angles_deg`), ``f_px``, ``pp (2,)``, ``k (2,)``, ``c (3,)``, ``t_cam_table (3,)``,
    ``tilt_deg``, ``distance``; ``gauge``: ``{quantity: why}`` for those set to None.
    """
    if not result.usable or result.covariance is None:
        return None
    d = derived_sigmas(model, params, result, sigma)
    out = {"f_px": d["f_px"], "pp": [d["cx"], d["cy"]], "k": d["dist"][:2], "c": d["c"],
           "t_cam_table": d["t"], "tilt_deg": d["tilt_deg"], "distance": d["distance"]}
    out["gauge"] = gauge_reasons(model)
    out.update(dict.fromkeys(out["gauge"]))
    if model.motion == "turntable":
        out["angles_deg"] = d["angles_deg"]
        return out
    G = Gradient(result.covariance, sigma)
    rotvec = _rotvecs(model.value(params, "q_j"))
    grad = angle_about_axis_gradient_deg(rotvec, mean_axis(rotvec))
    out["angles_deg"] = [G.sigma({("frame", "q_j", j, a): grad[j, a] for a in range(3)})
                         for j in range(model.n_frames)]
    return out
