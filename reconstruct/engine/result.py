"""What a solve returns: :class:`Result` and the covariance of the active parameters."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reconstruct.geometry.problem import Params
from reconstruct.geometry.status import USABLE, Outcome


@dataclass
class Covariance:
    """Covariance of the active parameters in tangent coordinates (whitened residuals taken as unit
    variance, i.e. the information matrix is ``J^T J``; multiply by ``sigma_hat**2`` to use the
    estimated noise instead).

    Attributes
    ----------
    matrix : (n, n) joint covariance of the active frame and global tangent coordinates.
    index : list of (group, block, item, component), one per row of ``matrix``; ``group`` is
        ``"frame"`` or ``"global"``, ``item`` the frame index (0 for globals), ``component`` the
        tangent component within the block (a quaternion block has 3, half-angle radians).
    points : (n_points, pt, pt) marginal covariance of each point's tangent coordinates (rows and
        columns of inactive components are zero), or None for a problem without points.
    point_labels : list of (block, component) naming the ``pt`` point coordinates.
    """

    matrix: np.ndarray
    index: list
    points: np.ndarray | None
    point_labels: list
    n_frames: int
    tangent_sizes: dict

    def sigma(self, name: str) -> np.ndarray:
        """Standard deviations of block ``name``: ``(tangent_size,)`` for a global block,
        ``(n_items, tangent_size)`` for a frame or point block; NaN where a component is inactive."""
        cols = [i for i, (b, _) in enumerate(self.point_labels) if b == name]
        if cols and self.points is not None:
            var = self.points[:, cols, cols]
            return np.where(var > 0, np.sqrt(np.abs(var)), np.nan)
        rows = [i for i, entry in enumerate(self.index) if entry[1] == name]
        if not rows:
            known = sorted({e[1] for e in self.index} | {b for b, _ in self.point_labels})
            raise ValueError(f"no active block named {name!r}; blocks with a covariance: {known}")
        group = self.index[rows[0]][0]
        items = [self.index[i][2] for i in rows]
        comps = [self.index[i][3] for i in rows]
        out = np.full((self.n_frames if group == "frame" else 1, self.tangent_sizes[name]), np.nan)
        out[items, comps] = np.sqrt(np.diag(self.matrix)[rows])
        return out if group == "frame" else out[0]


@dataclass
class Result(Outcome):
    """Outcome of :func:`reconstruct.engine.solve`.

    Attributes
    ----------
    status : str
        ``"converged"`` (a tolerance was met; ``message`` says which), ``"max_iterations"``,
        ``"failed"`` (the damped normal equations could not be solved or predicted no decrease
        ``max_consecutive_invalid_steps`` times in a row), ``"nonfinite"`` (the model returned NaN or
        inf at the start), ``"degenerate"`` (fewer residuals than active parameters, or the normal
        equations at the solution are singular so the covariance does not exist).
    message : str
    usable : bool
        ``status`` is converged or max_iterations (the parameters are at least as good as the start).
    params : Params
    named : dict, ``problem.named(params)``.
    history : list of dict
        One entry per iteration (iteration 0 is the start): ``iteration``, ``round`` (robust round,
        0 first), ``cost`` (``0.5 sum rho(|r_k|^2)`` at the current iterate), ``rms_px``
        (``sqrt(sum_k |r_k|^2 / N_used)`` over the observations in use, of the whitened residuals
        without loss: pixels when the whitening is the identity), ``mu`` (trust radius after the
        iteration), ``step_norm`` (ambient norm of the step tried), ``accepted``, and every user metric.
    covariance : Covariance or None
    rejected : (N,) bool, observations rejected by the robust pass.
    iterations : int, LM iterations over all rounds.
    sigma_hat : float
        ``sqrt(sum_used |r_k|^2 / (k N_used - n_active))``, the estimated standard deviation of one
        whitened residual component (1 when the whitening matches the noise); NaN without redundancy.
    cost, initial_cost : float, final and starting cost of the last and first round.
    solver : str, the solver that ran.
    stats : dict, solver counters: for ``ceres`` the adapter cache's ``cache_calls``, ``cache_hits``,
        ``cache_misses`` (single-observation evaluations) and ``cache_passes`` (vectorized passes).
    """

    status: str
    message: str
    params: Params
    named: dict
    history: list = field(default_factory=list)
    covariance: Covariance | None = None
    rejected: np.ndarray | None = None
    iterations: int = 0
    sigma_hat: float = float("nan")
    cost: float = float("nan")
    initial_cost: float = float("nan")
    solver: str = ""
    stats: dict = field(default_factory=dict)

    @property
    def usable(self) -> bool:
        return self.status in USABLE
