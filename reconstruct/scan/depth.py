"""The depth reversal of section 10: the reflected twin of a solution, the one check that keeps a branch
(:func:`reflection_verdict` over :func:`common_cost`), and the mirror moves of an estimated camera."""

from __future__ import annotations

import numpy as np

from reconstruct.engine import SolveOptions
from reconstruct.engine.api import rejection_sigma
from reconstruct.engine.loss import correction
from reconstruct.geometry.align import align_similarity
from reconstruct.geometry.model import TurntableModel
from reconstruct.geometry.problem import Params
from reconstruct.geometry.rotations import quat_from_matrix, rz
from reconstruct.scan.gauge import _focal_blocks
from reconstruct.scan.sigmas import residual_sigma


def reflect_in_depth(model: TurntableModel, params: Params) -> Params:
    """The depth-reversed counterpart of a solution (section 10).

    Every frame's camera-frame points ``x_j`` go to ``S x_j + d`` with ``S = diag(1, 1, -1)`` and
    ``d = (0, 0, 2 z_0)``, ``z_0`` the depth of the object origin in frame 0: the reflection about
    the constant-depth plane through the object, which under orthography leaves every image
    unchanged. Frame 0 keeps its pose; the structure is ``p' = A_0^T (S x_0 + d - b_0)`` and free
    motion becomes ``A_j' = S A_j A_0^T S A_0``, ``b_j' = S b_j + d - S A_j A_0^T (b_0 + S d - S b_0)``
    (``x_j = A_j p + b_j``). A turntable cannot hold ``A_j'``, so its angles are mirrored,
    ``theta_j' = 2 theta_0 - theta_j``, and left to the re-solve.
    """
    A, b = model.cam_from_object(params)
    S = np.diag([1.0, 1.0, -1.0])
    d = np.array([0.0, 0.0, 2.0 * b[0, 2]])
    out = params.copy()
    x0 = params.points @ A[0].T + b[0]
    out.points[...] = (x0 @ S.T + d - b[0]) @ A[0]
    if model.motion == "turntable":
        out.frames[:, 0] = 2 * params.frames[0, 0] - params.frames[:, 0]
        return out
    G = np.einsum("ab,jbc,dc->jad", S, A, A[0])                   # S A_j A_0^T
    A_new = G @ S @ A[0]
    b_new = b @ S.T + d - np.einsum("jab,b->ja", G, b[0] + S @ d - S @ b[0])
    R_ct = model.R_cam_table(params)
    t_ct = model.t_cam_table(params)           # as in cam_from_object: (t_x, t_y, 1/eta) for P2
    c = model.value(params, "c")
    R_j = np.einsum("ba,jbc->jac", R_ct, A_new)
    t_j = (b_new - t_ct) @ R_ct + R_j @ c
    out.frames[:, :4] = quat_from_matrix(R_j)
    out.frames[:, 4:] = t_j
    return out


def camera_in_front(model: TurntableModel, params: Params) -> Params:
    """The exact mirror twin of a solution with a negative focal length, with a positive one.

    With the focal length free, ``x -> S x`` in the camera frame (``S = diag(1, 1, -1)``) together
    with ``f -> -f`` (P1) or ``eta -> -eta`` (P2: the reflection about the intermediate frame) leaves
    every image unchanged: the depth reversal is then exact, and only ``f > 0`` puts the camera in
    front. The twin is ``R_cam_table' = S R_cam_table S_y``, ``theta' = -theta``, points and ``c``
    reflected by ``S_y = diag(1, -1, 1)`` (table frame), ``t' = S t`` for turntable motion, and
    ``p' = S_y p``, ``A_j' = S A_j S_y``, ``b_j' = S b_j`` for free motion. Returns ``params``
    unchanged when ``f > 0``.
    """
    if model.f_px(params) > 0:
        return params
    S, S_y = np.diag([1.0, 1.0, -1.0]), np.diag([1.0, -1.0, 1.0])
    out = params.copy()
    out.points[...] = params.points @ S_y
    _, c_sl = model.block("c")
    out.globals_[c_sl] = params.globals_[c_sl] @ S_y
    if model.projection in ("p1", "opencv"):
        for name in _focal_blocks(model):
            _, f_sl = model.block(name)
            out.globals_[f_sl] = -params.globals_[f_sl]
        _, t_sl = model.block("t")
        out.globals_[t_sl] = S @ params.globals_[t_sl]
    else:
        _, e_sl = model.block("eta")
        out.globals_[e_sl] = -params.globals_[e_sl]
    R_ct = model.R_cam_table(params)
    if model.motion == "turntable":
        _, q_sl = model.block("q_cam_table")
        out.globals_[q_sl] = quat_from_matrix(S @ R_ct @ S_y)
        out.frames[:, 0] = -params.frames[:, 0]
        return out
    A, b = model.cam_from_object(params)
    t_ct = model.t_cam_table(params)
    R_j = np.einsum("ba,bc,jcd,de->jae", R_ct, S, A, S_y)
    out.frames[:, :4] = quat_from_matrix(R_j)
    out.frames[:, 4:] = ((b - t_ct) @ S) @ R_ct + R_j @ out.globals_[c_sl]     # t' = S t
    return out


def turn_to_convention(model: TurntableModel, params: Params) -> Params:
    """Turn a turntable solution about the axis so that frame 0's camera centre lies in the table's
    ``-y`` half of the ``y-z`` plane, as ``R_cam_table = Rx(tilt)`` places it (turntable-sim's
    ``make_rig``): then ``R_cam_table`` and ``t_cam_table`` read like the simulator's (``tilt_deg``,
    the angle between the axes, does not depend on the turn).

    The turn is a gauge move of turntable SfM with the camera estimated: points and ``c`` go to
    ``Rz(a) p``, ``R_cam_table`` to ``R_cam_table Rz(-a)``; every image is unchanged.
    """
    A, b = model.cam_from_object(params)
    centre = -A[0].T @ b[0]
    a = -np.pi / 2 - np.arctan2(centre[1], centre[0])
    Rz_a = rz(np.array([a]))[0]
    out = params.copy()
    out.points[...] = params.points @ Rz_a.T
    _, c_sl = model.block("c")
    out.globals_[c_sl] = Rz_a @ params.globals_[c_sl]
    _, q_sl = model.block("q_cam_table")
    out.globals_[q_sl] = quat_from_matrix(model.R_cam_table(params) @ Rz_a.T)
    return out


def common_cost(model: TurntableModel, a, b, options: SolveOptions) -> tuple[float, float]:
    """The engine's cost ``0.5 sum rho(|r|^2)`` (``options.loss``) of engine results ``a`` and ``b``
    over the same observations.

    Without ``options.reject_sigma``: over the observations neither rejected. With it: over every
    observation, each whitened residual shortened to at most ``reject_sigma`` times the smaller
    :func:`robust_sigma` of the two (floored like the engine's pass): the truncated quadratic the
    3-sigma pass stands for, so an observation only one branch rejected counts against that branch
    at the threshold. Compared over only the observations neither rejected, a branch that rejected
    the observations contradicting it looked better (measured: a depth-reversed free-motion solve,
    30 % of the size off, kept over the right one with 3 more observations rejected)."""
    res = [model.evaluate(x.params, jacobians=False).residuals for x in (a, b)]
    if options.reject_sigma is None:
        used = ~(a.rejected | b.rejected)
        res = [r[used] for r in res]
    else:
        norms = [np.sqrt(np.einsum("nk,nk->n", r, r)) for r in res]
        sigma = min(rejection_sigma(n, model.residual_dim) for n in norms)
        cap = options.reject_sigma * sigma
        res = [r * np.minimum(1.0, cap / np.maximum(n, 1e-300))[:, None] for r, n in zip(res, norms)]
    return tuple(float(np.sum(correction(options.loss, options.loss_scale, r)[0])) for r in res)


def reflection_verdict(model: TurntableModel, direct, flipped, metrics: dict, options: SolveOptions,
                       sign_decides: bool = True) -> dict:
    """Which of the two depth branches (section 10) to keep, and how clearly the data decide.

    A branch with every observation in front of the camera beats one with observations behind it
    (a scene behind the camera is no solution, however well it fits). Otherwise the reflection is
    kept when its :func:`common_cost` (the same observations for both, with ``options.reject_sigma``
    what a branch rejected counted at the threshold) is lower by more than ``1e-3`` of the direct
    cost (and ``1e-8`` per observation: at zero noise both are rounding, :func:`clearly_lower`).
    ``sign_decides`` False skips the in-front rule (projective structure, eq. 7, has no depth sign).

    Returns
    -------
    dict: ``reflected`` (bool), ``chi2_gap`` (twice the cost of the discarded branch minus the
    kept one's, over the square of the kept branch's :func:`residual_sigma`: the chi-square
    difference at the noise the residuals show, not the stated one; > 0 when the kept one fits
    better), ``behind`` and ``behind_discarded`` (observations
    behind the camera), ``gap_rel`` (RMS difference of the two structures after the best similarity,
    over the RMS distance of the kept points from their centroid) and, with truth metrics,
    ``err3d_kept`` / ``err3d_discarded``. None of the numbers when a branch is not usable.
    """
    if not (direct.usable and flipped.usable):
        return {"reflected": bool(flipped.usable)}
    behind_d, behind_f = (int(np.sum(~model.in_front(r.params))) for r in (direct, flipped))
    cost_d, cost_f = common_cost(model, direct, flipped, options)
    if sign_decides and (behind_d == 0) != (behind_f == 0):
        reflected = behind_f == 0
    else:
        reflected = clearly_lower(cost_f, cost_d, model.n_observations)
    kept, other = (flipped, direct) if reflected else (direct, flipped)
    X = kept.params.points
    size = float(np.sqrt(np.mean(np.sum((X - X.mean(0)) ** 2, axis=1))))
    sigma = residual_sigma(model, kept.params, kept.rejected)
    variance = sigma ** 2 if sigma > 0 else 1.0
    out = {"reflected": bool(reflected),
           "chi2_gap": 2.0 * ((cost_d - cost_f) if reflected else (cost_f - cost_d)) / variance,
           "behind": behind_f if reflected else behind_d,
           "behind_discarded": behind_d if reflected else behind_f,
           "gap_rel": align_similarity(other.params.points, X).rms / max(size, 1e-300)}
    if "err3d_similarity" in metrics:
        out["err3d_kept"] = float(metrics["err3d_similarity"](kept.params))
        out["err3d_discarded"] = float(metrics["err3d_similarity"](other.params))
    return out


def clearly_lower(cost: float, than: float, n_observations: int) -> bool:
    """Whether ``cost`` is lower than ``than`` by more than ``1e-3`` of it and ``1e-8`` per
    observation (at zero noise both costs are rounding): the margin a reflection must win by."""
    return cost < than - max(1e-3 * than, 1e-8 * n_observations)


def depth_checked_solve(model: TurntableModel, start: Params, run, probe_iterations: int, iterations: int,
                        reject: float | None, cost_options: SolveOptions, metrics: dict | None = None,
                        reflect=reflect_in_depth, sign_decides: bool = True):
    """The one depth check of section 10, for every scan driver.

    The solve first runs ``probe_iterations`` from ``start``; from there it continues both as it is
    and reflected in depth (``reflect(model, params)``, default :func:`reflect_in_depth`) for
    ``iterations`` with the rejection ``reject``, and keeps one by :func:`reflection_verdict` (the
    costs compared over the same observations, :func:`common_cost` under ``cost_options``). The probe
    matters: on the 1° sphere test with free motion some starts head for the depth-reversed solution
    along a long, nearly flat valley (err3d still 40 after 100 iterations), while the reflection of
    the probe converges in 10-30.

    Parameters
    ----------
    run : callable ``(start, iterations, reject_sigma) -> engine Result``, the driver's solve.

    Returns
    -------
    (probe, kept, verdict): engine Results of the probe and of the branch kept (the probe itself
    when it failed), and :func:`reflection_verdict`'s dict plus ``discarded_iterations`` (None when
    the probe failed).
    """
    probe = run(start, probe_iterations, None)
    if not probe.usable:
        return probe, probe, None
    direct = run(probe.params, iterations, reject)
    flipped = run(reflect(model, probe.params), iterations, reject)
    verdict = reflection_verdict(model, direct, flipped, metrics or {}, cost_options, sign_decides)
    kept, other = (flipped, direct) if verdict["reflected"] else (direct, flipped)
    verdict["discarded_iterations"] = int(other.iterations)
    return probe, kept, verdict


#: two depth branches whose chi-square differs by less than this are not told apart by the data
#: (9 = a 3-sigma difference for one degree of freedom)
AMBIGUOUS_CHI2 = 9.0


#: ... when their structures differ by more than this fraction of the structure's size (RMS radius);
#: below it both branches found the same solution
AMBIGUOUS_GAP_REL = 0.1


def ambiguous(verdict: dict | None) -> bool:
    """Whether a :func:`reflection_verdict` leaves the depth undecided: the discarded branch in
    front of the camera, a different structure (``gap_rel > AMBIGUOUS_GAP_REL``) and a chi-square
    within ``AMBIGUOUS_CHI2`` of the kept one."""
    return bool(verdict and "chi2_gap" in verdict and verdict["chi2_gap"] < AMBIGUOUS_CHI2
                and verdict["gap_rel"] > AMBIGUOUS_GAP_REL and verdict["behind_discarded"] == 0)
