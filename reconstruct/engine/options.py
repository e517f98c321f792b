"""Options of the Levenberg-Marquardt engine (data, configuration and options are three things)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from reconstruct.engine.linear import LINEAR_SOLVERS
from reconstruct.engine.loss import LOSSES

SOLVERS = ("schur", "ceres", "auto")



@dataclass
class SolveOptions:
    """How :func:`reconstruct.engine.solve` runs. Defaults are Ceres' own.

    Attributes
    ----------
    solver : {"schur", "ceres", "auto"}
        ``auto`` is ``schur``: it runs the same iterations as ``ceres`` and was faster at every size
        measured (bench/engine.py: 28x at 2k observations, 22x at 50k).
    linear_solver : {"auto", "dense_schur", "sparse_schur", "iterative_schur"}
        How ``schur`` solves the reduced (frames + globals) system (Ceres' names): dense Cholesky,
        sparse Cholesky (SciPy's SuperLU, symmetric mode) or conjugate gradients with the block
        Jacobi preconditioner; ``auto`` is dense up to 2000 active frame and global coordinates,
        sparse beyond. The ``ceres`` solver ignores it.
    cg_tolerance : float
        ``iterative_schur`` stops when the residual of the reduced system is this fraction of its
        right-hand side (1e-10 gives the dense step to about 1e-8; Ceres' inexact default 0.1
        would change the iterates).
    max_cg_iterations : int
        ``iterative_schur`` takes at most this many conjugate-gradient steps per solve (Ceres'
        ``max_linear_solver_iterations``), then the last iterate.
    max_iterations : int
        Ceres' ``max_num_iterations``, per robust round.
    function_tolerance : float
        Stop when ``|cost change| <= function_tolerance * cost``.
    gradient_tolerance : float
        Stop when the max-norm of ``x - Plus(x, -gradient)`` is at most this.
    parameter_tolerance : float
        Stop when ``|step| <= parameter_tolerance * (|x| + parameter_tolerance)`` (ambient norms).
    initial_trust_radius, max_trust_radius, min_trust_radius : float
        ``mu`` of the LM damping ``D / mu``; the solve stops when ``mu`` drops below the minimum.
    min_relative_decrease : float
        A step is accepted when actual / predicted cost decrease exceeds this.
    min_diagonal, max_diagonal : float
        Clamp of ``diag(J^T J)`` (of the Jacobi-scaled Jacobian) before it becomes the damping ``D``.
    jacobi_scaling : bool
        Ceres' column scaling ``1 / (1 + |J_i|)`` fixed at iteration 0; it only changes where the
        diagonal clamp bites.
    max_consecutive_invalid_steps : int
        Linear solves that fail (not positive definite, no predicted decrease) in a row before giving up.
    loss : {"none", "huber", "cauchy"}
    loss_scale : float
        Ceres' ``a`` of the loss, in whitened units (standard deviations).
    reject_sigma : float or None
        After convergence reject observations whose whitened residual norm exceeds
        ``reject_sigma * sigma`` and solve again (paper section 4.2); None disables.
    max_rejection_rounds : int
        At most this many rejection rounds (each followed by a re-solve).
    metrics : dict of str -> callable(Params) -> float
        Evaluated at the current parameters after every iteration and stored in the history.
    progress : bool
        Show a tqdm bar over iterations.
    compute_covariance : bool
        Compute the covariance of the active parameters at the solution.
    """

    solver: str = "auto"
    linear_solver: str = "auto"
    cg_tolerance: float = 1e-10
    max_cg_iterations: int = 500
    max_iterations: int = 50
    function_tolerance: float = 1e-6
    gradient_tolerance: float = 1e-10
    parameter_tolerance: float = 1e-8
    initial_trust_radius: float = 1e4
    max_trust_radius: float = 1e16
    min_trust_radius: float = 1e-32
    min_relative_decrease: float = 1e-3
    min_diagonal: float = 1e-6
    max_diagonal: float = 1e32
    jacobi_scaling: bool = True
    max_consecutive_invalid_steps: int = 5
    loss: str = "none"
    loss_scale: float = 1.0
    reject_sigma: float | None = 3.0
    max_rejection_rounds: int = 3
    metrics: dict[str, Callable] = field(default_factory=dict)
    progress: bool = False
    compute_covariance: bool = False

    def check(self) -> None:
        """Raise ``ValueError`` naming the first option that is out of range."""
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.linear_solver not in LINEAR_SOLVERS:
            raise ValueError(f"linear_solver must be one of {LINEAR_SOLVERS}, got {self.linear_solver!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        for name in ("max_iterations", "max_consecutive_invalid_steps", "max_cg_iterations"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if (not isinstance(self.max_rejection_rounds, int) or isinstance(self.max_rejection_rounds, bool)
                or self.max_rejection_rounds < 0):
            raise ValueError(f"max_rejection_rounds must be an integer >= 0, got {self.max_rejection_rounds!r}")
        for name in ("function_tolerance", "gradient_tolerance", "parameter_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 <= v < float("inf")):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        for name in ("initial_trust_radius", "max_trust_radius", "min_trust_radius", "min_diagonal",
                     "max_diagonal", "loss_scale", "cg_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v < float("inf")):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not self.min_trust_radius <= self.initial_trust_radius <= self.max_trust_radius:
            raise ValueError("need min_trust_radius <= initial_trust_radius <= max_trust_radius, got "
                             f"{self.min_trust_radius}, {self.initial_trust_radius}, {self.max_trust_radius}")
        if self.min_diagonal > self.max_diagonal:
            raise ValueError(f"min_diagonal {self.min_diagonal} exceeds max_diagonal {self.max_diagonal}")
        if not 0 <= self.min_relative_decrease < 1:
            raise ValueError(f"min_relative_decrease must lie in [0, 1), got {self.min_relative_decrease!r}")
        if self.reject_sigma is not None and not (isinstance(self.reject_sigma, (int, float))
                                                  and 0 < self.reject_sigma < float("inf")):
            raise ValueError(f"reject_sigma must be None or a finite number > 0, got {self.reject_sigma!r}")
        if not isinstance(self.metrics, dict) or not all(
                isinstance(k, str) and callable(f) for k, f in self.metrics.items()):
            raise ValueError("metrics must be a dict of name (str) -> callable(Params) -> float")
        reserved = {"iteration", "cost", "rms_px", "mu", "step_norm", "accepted", "round"}
        if reserved & set(self.metrics):
            raise ValueError(f"metric names must not be one of {sorted(reserved)}")
