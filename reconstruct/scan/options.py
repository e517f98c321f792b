"""How a scan runs: :class:`SfmOptions` and its checks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruct.engine import SolveOptions
from reconstruct.engine.loss import LOSSES


MODES = ("turntable", "free")


#: Huber and Cauchy scales (standard deviations) of 95 % asymptotic efficiency under Gaussian noise
ROBUST_SCALES = {"none": 1.0, "huber": 1.345, "cauchy": 2.3849}


ANGLE_STARTS = ("auto", "flat", "pairs")


@dataclass
class SfmOptions:
    """How :func:`reconstruct` runs.

    Attributes
    ----------
    mode : {"turntable", "free"}
    refine_camera : bool
        Also estimate the camera: turntable ``q_cam_table``, ``t`` and ``f`` (or ``s, eta``), the
        principal point known; free motion the focal length (P1).
    projection : {"p1", "p2"}, default "p2" (the paper's eq. 6); free motion with ``refine_camera``
        uses P1.
    batch_max_frames : int, solve all frames at once up to this many frames, or when the frame-pair
        steps (:func:`pair_step_angles`, computed unless ``angle_start`` is "flat" or "auto" with
        ``refine_camera``) add up to at most ``INCREMENTAL_MIN_TOTAL_DEG``; else incrementally.
    initial_frames : int, frames in the first window of the incremental scheme (>= 3).
    growth : float, the window grows by ``max(1, round(growth * size))`` frames per stage.
    stage_iterations : int, LM iterations per intermediate stage.
    max_iterations : int, LM iterations of the final solve, per robust round.
    reject_sigma : float or None, 3-sigma rejection of the final solve (None: off).
    loss : {"none", "huber", "cauchy"}, the engine's robust loss, in every stage.
    loss_scale : float or None, its scale in standard deviations (``SolveOptions.loss_scale``);
        None takes the scale of 95 % efficiency under Gaussian noise (``ROBUST_SCALES``).
    angle_start : {"auto", "flat", "pairs"}, default "auto"
        The start of the motion. ``flat`` is the paper's (every angle 0, free motion identity
        rotations); ``pairs`` chains the turntable steps estimated from pairs of frames with the
        camera known (:func:`pair_step_angles`; free motion starts at ``Rz(theta_j)``); ``auto``
        takes ``pairs`` when the camera is known (no ``refine_camera``) and the median estimated
        step exceeds ``PAIRS_MIN_STEP_DEG``, else ``flat``.
    depth_check : bool, try the depth-reversed solution (section 10) in the first and last stage.
    depth_probe_iterations : int, iterations before the reflection is tried (see ``_solve_stage``).
    track_rejection_rounds : int, rounds per stage that drop whole tracks (:func:`bad_tracks`;
        only with ``reject_sigma``).
    solver : {"schur", "ceres", "auto"}, default "schur" (numpy Schur LM: much faster than the
        Python callbacks of "ceres" at every size measured here)
    sigma_px : float, observation standard deviation when the tracks carry none.
    truth_metrics : tuple of {"similarity", "affine", "projective"}, 3D errors recorded per iteration
        when the truth is given (projective is slow: off by default).
    progress : bool, tqdm bars over stages and iterations.
    refine_intrinsics : bool, with ``refine_camera``: also the focal length (False: only the pose,
        the intrinsics of e.g. an OpenCV YAML kept as they are).
    """

    mode: str = "turntable"
    refine_camera: bool = False
    projection: str = "p2"
    batch_max_frames: int = 12
    initial_frames: int = 5
    growth: float = 0.25
    stage_iterations: int = 15
    max_iterations: int = 50
    reject_sigma: float | None = 3.0
    loss: str = "none"
    loss_scale: float | None = None
    angle_start: str = "auto"
    depth_check: bool = True
    depth_probe_iterations: int = 8
    track_rejection_rounds: int = 2
    solver: str = "schur"
    sigma_px: float = 1.0
    truth_metrics: tuple = ("similarity",)
    progress: bool = False
    refine_intrinsics: bool = True

    def check(self) -> None:
        """Raise ``ValueError`` naming the first option out of range."""
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.projection not in ("p1", "p2"):
            raise ValueError(f"projection must be 'p1' or 'p2', got {self.projection!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if self.loss_scale is not None and not (isinstance(self.loss_scale, (int, float))
                                                and 0 < self.loss_scale < float("inf")):
            raise ValueError(f"loss_scale must be None or a finite number > 0, got {self.loss_scale!r}")
        if self.angle_start not in ANGLE_STARTS:
            raise ValueError(f"angle_start must be one of {ANGLE_STARTS}, got {self.angle_start!r}")
        for name, low in (("batch_max_frames", 3), ("initial_frames", 3), ("stage_iterations", 1),
                          ("max_iterations", 1), ("depth_probe_iterations", 1),
                          ("track_rejection_rounds", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
        if not (isinstance(self.growth, (int, float)) and 0 < self.growth <= 10):
            raise ValueError(f"growth must be a number in (0, 10], got {self.growth!r}")
        if not (np.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise ValueError(f"sigma_px must be a finite number > 0, got {self.sigma_px!r}")
        bad = set(self.truth_metrics) - {"similarity", "affine", "projective"}
        if bad:
            raise ValueError(f"truth_metrics must be among similarity, affine, projective, got {sorted(bad)}")

    def solve_options(self, **values) -> SolveOptions:
        """The engine options of a stage: solver and robust loss from here, the rest from ``values``."""
        scale = ROBUST_SCALES[self.loss] if self.loss_scale is None else self.loss_scale
        return SolveOptions(solver=self.solver, loss=self.loss, loss_scale=scale, **values)
