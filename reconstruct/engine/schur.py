"""The ``schur`` solver: Levenberg-Marquardt with Ceres' trust-region schedule, in numpy.

One iteration (as ``ceres::internal::TrustRegionMinimizer`` with ``LEVENBERG_MARQUARDT``):

1. solve ``(J^T J + D / mu) delta = -J^T r`` with ``D = clamp(diag(J^T J))`` (of the Jacobi-scaled
   Jacobian, see :func:`~reconstruct.engine.normal.damping`) by the Schur complement;
   a failed solve or ``model decrease <= 0`` is an *invalid* step: ``mu /= v; v *= 2``;
2. ``x' = Plus(x, delta)``; stop if ``|x' - x| <= parameter_tolerance (|x| + parameter_tolerance)``
   or ``|cost - cost'| <= function_tolerance cost`` (the candidate is then *not* taken, as in Ceres);
3. ``rho = (cost - cost') / model decrease``; if ``rho > min_relative_decrease`` accept and
   ``mu /= max(1/3, 1 - (2 rho - 1)^3)`` (capped at ``max_trust_radius``), ``v = 2``; otherwise
   ``mu /= v; v *= 2``;
4. stop on ``max_iterations``, on the gradient tolerance (after an accepted step) or when
   ``mu <= min_trust_radius``.
"""

from __future__ import annotations

import numpy as np

from reconstruct.engine.checks import check_evaluation
from reconstruct.engine.history import Recorder
from reconstruct.engine.layout import Layout
from reconstruct.engine.linear import resolve
from reconstruct.engine.normal import (Structure, damping, gradient, jacobi_scale, linearize,
                                       robust_cost, solve_step)
from reconstruct.engine.options import SolveOptions
from reconstruct.geometry.problem import Evaluation, LeastSquaresProblem, Params


def finite(ev: Evaluation, used: np.ndarray) -> bool:
    """Whether the residuals and Jacobians of the used observations are all finite (an array is
    when its sum is: NaN and inf propagate; only an overflowing sum needs the elementwise test)."""
    for a in (ev.residuals, ev.J_point, ev.J_frame, ev.J_global):
        if (a is not None and not np.isfinite(a.sum()) and not np.isfinite(a).all()
                and not np.isfinite(a[used]).all()):
            return False
    return True


def residuals_only(ev: Evaluation) -> Evaluation:
    """``ev`` without its Jacobians, once the linearization holds them (at a million BAL
    observations they are 190 MB, and the candidate's are evaluated beside them)."""
    return Evaluation(ev.residuals, None, None, None)


def gradient_max_norm(layout: Layout, x: Params, g_points: np.ndarray, g_c: np.ndarray) -> float:
    """Ceres' ``|x - Plus(x, -g)|_inf`` in ambient coordinates."""
    moved = layout.plus(x, -g_points, -g_c)
    diff = layout.state_vector(x) - layout.state_vector(moved)
    return float(np.max(np.abs(diff))) if diff.size else 0.0


def run_schur(problem: LeastSquaresProblem, x0: Params, options: SolveOptions, used: np.ndarray,
              recorder: Recorder) -> tuple[Params, str, str]:
    """Minimize from ``x0`` over the observations ``used``; returns (params, status, message)."""
    layout = Layout(problem)
    st = Structure(layout, problem.ipoint, problem.iframe, used,
                   linear_solver=resolve(options.linear_solver, layout.c_active.size),
                   iterative_tolerance=options.cg_tolerance, max_linear_iterations=options.max_cg_iterations)
    try:
        return _minimize(problem, x0, options, used, recorder, layout, st)
    finally:
        if st.linear_iterations:
            recorder.stats["cg_solves"] = recorder.stats.get("cg_solves", 0) + len(st.linear_iterations)
            recorder.stats["cg_iterations"] = (recorder.stats.get("cg_iterations", 0)
                                               + int(sum(st.linear_iterations)))


def _minimize(problem, x0, options, used, recorder, layout, st):
    loss, a = options.loss, options.loss_scale
    x = x0.copy()
    ev = problem.evaluate(x, jacobians=True)
    check_evaluation(problem, ev)
    if not finite(ev, used):
        return x, "nonfinite", "the model returned NaN or inf residuals or Jacobians at the start"
    lin = linearize(problem, st, x, ev, loss, a)
    ev = residuals_only(ev)
    if options.jacobi_scaling:
        s_p, s_c = jacobi_scale(lin, layout)
    else:
        s_p, s_c = np.ones((layout.n_points if layout.points_solved else 0, layout.pt)), np.ones(layout.n_c)
    D_p, D_c = damping(lin, layout, s_p, s_c, options.min_diagonal, options.max_diagonal)
    mu, v = options.initial_trust_radius, 2.0
    accepted, invalid, iteration = True, 0, 0
    recorder.record(iteration=0, x=x, residuals=ev.residuals, cost=lin.cost, mu=mu, step_norm=0.0,
                    accepted=True)
    while True:
        if iteration >= options.max_iterations:
            return x, "max_iterations", f"maximum number of iterations reached ({iteration})"
        if accepted:
            g_max = gradient_max_norm(layout, x, *gradient(lin, layout))
            if g_max <= options.gradient_tolerance:
                return x, "converged", (f"gradient tolerance reached: max norm {g_max:.3e} <= "
                                        f"{options.gradient_tolerance:.3e}")
        if mu <= options.min_trust_radius:
            return x, "converged", f"minimum trust region radius reached: {mu:.3e}"
        iteration += 1
        step = solve_step(lin, st, D_p, D_c, mu)
        if step is None or not step.model_cost_change > 0:
            invalid += 1
            if invalid >= options.max_consecutive_invalid_steps:
                return x, "failed", (f"{invalid} consecutive invalid steps: the damped normal "
                                     "equations are not positive definite or predict no decrease")
            mu, v, accepted = mu / v, v * 2.0, False
            recorder.record(iteration=iteration, x=x, residuals=ev.residuals, cost=lin.cost, mu=mu,
                            step_norm=0.0, accepted=False)
            continue
        invalid = 0
        candidate = layout.plus(x, step.points, step.c)
        # After an accepted step the next is usually accepted too: evaluate the Jacobian with the
        # residuals then (one model pass instead of two); after a rejection ask for residuals only.
        with_jacobians = accepted
        ev_c = problem.evaluate(candidate, jacobians=with_jacobians)
        cost_c = robust_cost(ev_c, loss, a, used)
        x_state = layout.state_vector(x)
        step_norm = float(np.linalg.norm(layout.state_vector(candidate) - x_state))
        x_norm = float(np.linalg.norm(x_state))
        if step_norm <= options.parameter_tolerance * (x_norm + options.parameter_tolerance):
            return x, "converged", (f"parameter tolerance reached: relative step "
                                    f"{step_norm / (x_norm + options.parameter_tolerance):.3e} <= "
                                    f"{options.parameter_tolerance:.3e}")
        cost_change = lin.cost - cost_c
        if abs(cost_change) <= options.function_tolerance * lin.cost:
            return x, "converged", (f"function tolerance reached: |cost change| / cost "
                                    f"{abs(cost_change) / lin.cost:.3e} <= {options.function_tolerance:.3e}")
        rho = cost_change / step.model_cost_change
        if rho > options.min_relative_decrease:
            ev_new = ev_c if with_jacobians else problem.evaluate(candidate, jacobians=True)
            if not finite(ev_new, used):
                return x, "failed", "the model returned a NaN or inf Jacobian at an accepted step"
            x, ev = candidate, ev_new
            lin = linearize(problem, st, x, ev, loss, a)
            ev = residuals_only(ev)
            D_p, D_c = damping(lin, layout, s_p, s_c, options.min_diagonal, options.max_diagonal)
            mu = min(options.max_trust_radius, mu / max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3))
            v, accepted = 2.0, True
        else:
            mu, v, accepted = mu / v, v * 2.0, False
        recorder.record(iteration=iteration, x=x, residuals=ev.residuals, cost=lin.cost, mu=mu,
                        step_norm=step_norm, accepted=accepted)
