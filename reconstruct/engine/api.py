"""``solve(problem, params0, options) -> Result``: validation, the robust rounds and dispatch."""

from __future__ import annotations

import numpy as np
from scipy.special import gammaincinv

from reconstruct.engine.history import Recorder
from reconstruct.engine.layout import Layout
from reconstruct.engine.normal import Structure, covariance_blocks, linearize
from reconstruct.engine.options import SolveOptions
from reconstruct.engine.result import USABLE, Covariance, Result
from reconstruct.engine.schur import run_schur
from reconstruct.geometry.problem import QUATERNION, LeastSquaresProblem, Params, block_slices

#: a quaternion block must have unit norm to this accuracy (Ceres' plus keeps, but does not
#: restore, the norm; 1e-6 is far above rounding and far below any meaningful rotation error).
UNIT_QUATERNION_TOL = 1e-6


def _check_quaternions(problem: LeastSquaresProblem, params: Params) -> None:
    for what, blocks, arr in (("points", problem.point_blocks, params.points),
                              ("frames", problem.frame_blocks, params.frames),
                              ("globals_", problem.global_blocks, np.atleast_2d(params.globals_))):
        sl = block_slices(blocks)
        for b in blocks:
            if b.manifold == QUATERNION and arr.shape[0]:
                norm = np.linalg.norm(arr[:, sl[b.name]], axis=1)
                if np.any(np.abs(norm - 1.0) > UNIT_QUATERNION_TOL):
                    raise ValueError(f"params.{what} block {b.name!r} is a quaternion and must have unit "
                                     f"norm, got norms in [{norm.min():.6g}, {norm.max():.6g}]")


def check_inputs(problem: LeastSquaresProblem, params0: Params, options: SolveOptions) -> None:
    """Raise ``ValueError`` naming what is wrong with the problem, the start or the options (the
    shapes the model returns are checked by the solvers on their first evaluation)."""
    if not isinstance(problem, LeastSquaresProblem):
        raise ValueError(f"problem must be a LeastSquaresProblem, got {type(problem).__name__}")
    if not isinstance(params0, Params):
        raise ValueError(f"params0 must be a Params, got {type(params0).__name__}")
    if not isinstance(options, SolveOptions):
        raise ValueError(f"options must be a SolveOptions, got {type(options).__name__}")
    options.check()
    problem.check_layout()
    problem.check_params(params0)
    _check_quaternions(problem, params0)


def _solver_name(options: SolveOptions) -> str:
    return "schur" if options.solver == "auto" else options.solver


def _run(solver: str, problem, x, options, used, recorder):
    if solver == "ceres":
        from reconstruct.engine.ceres_solver import run_ceres   # pyceres only when asked for
        return run_ceres(problem, x, options, used, recorder)
    return run_schur(problem, x, options, used, recorder)


def robust_sigma(norms: np.ndarray, k: int) -> float:
    """Noise standard deviation from the median whitened residual norm: for Gaussian noise
    ``|r_k| / sigma`` is chi-distributed with ``k`` degrees of freedom (Rayleigh for ``k = 2``), so
    ``sigma = median |r_k| / median(chi_k)``; unaffected by up to half the observations being outliers."""
    median_chi = np.sqrt(2.0 * gammaincinv(0.5 * k, 0.5))  # chi_k median = sqrt(chi2_k median)
    return float(np.median(norms) / median_chi)


#: the noise the 3-sigma pass works with is never taken below this fraction of the stated one (the
#: whitening): on exact data the median residual is rounding (1e-6 px in tracks.csv), and 3 times
#: that would reject ~1 % of exact observations; a hundredth of the stated sigma is far below the
#: noise of any detector stated at a sensible sigma, and far above rounding
REJECTION_SIGMA_FLOOR = 1e-2


def rejection_sigma(norms: np.ndarray, k: int) -> float:
    """The noise the 3-sigma pass works with: :func:`robust_sigma`, at least ``REJECTION_SIGMA_FLOOR``."""
    return max(robust_sigma(norms, k), REJECTION_SIGMA_FLOOR)


def rejection(problem: LeastSquaresProblem, x: Params, rejected: np.ndarray, reject_sigma: float) -> np.ndarray:
    """One round of the paper's 3-sigma rejection (section 4.2); returns the new rejected mask (N,).

    An observation is an outlier candidate when its whitened residual norm exceeds
    ``reject_sigma`` times :func:`robust_sigma` (at least ``REJECTION_SIGMA_FLOOR``). A gross outlier drags its point along in the
    least-squares fit, so the point's other observations become candidates too; rejecting them all
    would leave the point underdetermined at its wrong position. So each round rejects only the worst
    new candidate of each estimated point (every candidate when the points are known or absent), and
    a rejected observation comes back once its residual at the new fit is below the threshold.
    """
    r = problem.evaluate(x, jacobians=False).residuals
    norms = np.sqrt(np.einsum("nk,nk->n", r, r))
    sigma = rejection_sigma(norms, problem.residual_dim)
    above = norms > reject_sigma * sigma
    new = above & ~rejected
    if Layout(problem).points_solved and new.any():
        cand = np.flatnonzero(new)
        order = cand[np.lexsort((-norms[cand], problem.ipoint[cand]))]   # by point, worst first
        first = np.ones(order.size, bool)
        first[1:] = problem.ipoint[order[1:]] != problem.ipoint[order[:-1]]
        new = np.zeros_like(new)
        new[order[first]] = True
    return (rejected & above) | new


def build_covariance(layout: Layout, C_c: np.ndarray, C_points: np.ndarray | None) -> Covariance:
    """Attach the (group, block, item, component) index to covariance blocks of the active
    reduced coordinates and of the points."""
    f_labels, g_labels = layout.frame.labels(), layout.glob.labels()
    index = []
    for c in layout.c_active:
        if c < layout.nfft:
            name, _, comp = f_labels[layout.f_cols[c % layout.ft]]
            index.append(("frame", name, int(c // layout.ft), comp))
        else:
            name, _, comp = g_labels[layout.g_cols[c - layout.nfft]]
            index.append(("global", name, 0, comp))
    sizes = {b.name: b.tangent_size for b in layout.point.blocks + layout.frame.blocks + layout.glob.blocks}
    return Covariance(C_c, index, C_points, [(n, c) for n, _, c in layout.point.labels()],
                      layout.n_frames, sizes)


def _schur_covariance(problem, x, options, used) -> Covariance:
    layout = Layout(problem)
    st = Structure(layout, problem.ipoint, problem.iframe, used)
    lin = linearize(problem, st, x, problem.evaluate(x, jacobians=True), options.loss, options.loss_scale)
    return build_covariance(layout, *covariance_blocks(lin, st))


def solve(problem: LeastSquaresProblem, params0: Params, options: SolveOptions | None = None) -> Result:
    """Minimize ``0.5 sum_k rho(|r_k|^2)`` of ``problem`` from ``params0``.

    Parameters
    ----------
    problem : LeastSquaresProblem
    params0 : Params, the start (not modified).
    options : SolveOptions, defaults if None.

    Returns
    -------
    Result
        Bad input raises ``ValueError``; a solve that does not converge returns a Result whose
        ``status`` and ``message`` say why.
    """
    options = SolveOptions() if options is None else options
    check_inputs(problem, params0, options)
    solver = _solver_name(options)
    layout = Layout(problem)
    n, k = problem.n_observations, problem.residual_dim
    used = np.ones(n, bool)
    x = params0.copy()
    recorder = Recorder(options.metrics, options.progress, options.max_iterations)
    notes = []
    try:
        for round_index in range(options.max_rejection_rounds + 1):
            recorder.start_round(round_index, used)
            x, status, message = _run(solver, problem, x, options, used, recorder)
            if (status not in USABLE or options.reject_sigma is None
                    or round_index == options.max_rejection_rounds):
                break
            keep = ~rejection(problem, x, ~used, options.reject_sigma)
            if np.array_equal(keep, used):
                break
            if k * keep.sum() < min(layout.n_active, k * used.sum()):
                notes.append(f"rejection round {round_index + 1} skipped: it would leave fewer "
                             "residuals than active parameters")
                break
            used = keep
    finally:
        recorder.close()
    r = problem.evaluate(x, jacobians=False).residuals[used]
    dof = k * int(used.sum()) - layout.n_active
    sigma_hat = float(np.sqrt(np.einsum("nk,nk->", r, r) / dof)) if dof > 0 else float("nan")
    if dof < 0 and status in USABLE:
        status, notes = "degenerate", notes + [f"underdetermined: {k * int(used.sum())} residuals for "
                                               f"{layout.n_active} active parameters"]
    history = recorder.history
    result = Result(status, "; ".join([message] + notes), x, problem.named(x), history,
                    rejected=~used, iterations=recorder.iterations, sigma_hat=sigma_hat,
                    cost=history[-1]["cost"] if history else float("nan"),
                    initial_cost=history[0]["cost"] if history else float("nan"), solver=solver,
                    stats=recorder.stats)
    if options.compute_covariance and result.usable:
        try:
            if solver == "ceres":
                from reconstruct.engine.ceres_solver import ceres_covariance
                C_c, C_points = ceres_covariance(problem, x, options, used)
                result.covariance = build_covariance(Layout(problem), C_c, C_points)
            else:
                result.covariance = _schur_covariance(problem, x, options, used)
        except np.linalg.LinAlgError as err:
            result.status = "degenerate"
            result.message += (f"; covariance: the normal equations at the solution are singular "
                               f"({err}); is a gauge freedom left unfixed?")
    return result
