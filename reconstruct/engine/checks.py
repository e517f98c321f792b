"""Checks of what a model returns, shared by both solvers."""

from __future__ import annotations

import numpy as np

from reconstruct.geometry.problem import Evaluation, LeastSquaresProblem


def check_evaluation(problem: LeastSquaresProblem, ev: Evaluation) -> None:
    """Raise ``ValueError`` if an :class:`Evaluation` of ``problem`` has the wrong shapes."""
    n, k = problem.n_observations, problem.residual_dim
    expected = (("residuals", ev.residuals, (n, k), True),
                ("J_point", ev.J_point, (n, k, problem.point_dim), bool(problem.point_dim)),
                ("J_frame", ev.J_frame, (n, k, problem.frame_dim), bool(problem.frame_dim)),
                ("J_global", ev.J_global, (n, k, problem.global_dim), bool(problem.global_dim)))
    for name, arr, shape, needed in expected:
        if needed and (arr is None or np.shape(arr) != shape):
            raise ValueError(f"problem.evaluate must return {name} of shape {shape}, got "
                             f"{None if arr is None else np.shape(arr)}")
