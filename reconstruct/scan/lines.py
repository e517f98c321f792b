"""Line segments in the engine (Szeliski & Kang 1993, sections 5 and 8.3).

Each 3D segment is its two endpoints, two ordinary points of the problem. An endpoint observation
is whitened with ``C = c⊥ n nᵀ + c∥ d dᵀ`` (eq. 13-14; ``d`` the observed segment direction, ``n``
its normal) and ``c∥ = C_PAR_RATIO c⊥`` (the paper: ``c∥ < 0.005 c⊥``), so a predicted endpoint
is held firmly across the observed line and only weakly along it, and segments and point tracks
are one kind of residual in one :class:`~reconstruct.geometry.model.TurntableModel`.

>>> inputs = segment_problem_inputs(segments, tracks)                       # doctest: +SKIP
>>> result = reconstruct_segments(inputs, camera, LineSfmOptions("turntable"),
...                               truth=LineTruth(segments=true_ends))        # doctest: +SKIP

The observations are :mod:`reconstruct.scan.inputs`' (:class:`~reconstruct.scan.inputs.ProblemInputs`);
the 3D error after the best alignment to the true lines is :mod:`reconstruct.geometry.line_align`'s;
the image side (a line detector and frame-to-frame matching) is :mod:`reconstruct.features.segments`;
the PLY of points and segments is :mod:`reconstruct.output.ply_lines`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reconstruct.engine import SolveOptions, solve
from reconstruct.geometry.line_align import align_to_lines
from reconstruct.geometry.model import TurntableModel
from reconstruct.geometry.problem import Params
from reconstruct.geometry.rig import Camera
from reconstruct.geometry.status import OK, Outcome
from reconstruct.scan.depth import depth_checked_solve
from reconstruct.scan.gauge import gauge_masks
from reconstruct.scan.inputs import ProblemInputs, build_model, perpendicular_px
from reconstruct.scan.options import MODES
from reconstruct.scan.result import angles_deg, per_frame_id, run_json, solution_json
from reconstruct.scan.starts import flat_start


# -- reconstruction ----------------------------------------------------------------------------------

@dataclass
class LineTruth:
    """Ground truth for error measures: ``points (n, 3)`` indexed by track id and ``segments
    (m, 2, 3)`` indexed by segment id (either may be None)."""

    points: np.ndarray | None = None
    segments: np.ndarray | None = None

    @classmethod
    def from_sim_truth(cls, truth: dict) -> "LineTruth":
        """From a simulator ``truth.json`` dict: lines scenes give segments (endpoints ``2s, 2s+1``
        of ``points``), other scenes give points."""
        pts = np.asarray(truth["points"], float)
        if truth.get("scene") == "lines":
            return cls(None, pts[np.asarray(truth["segments"], int)])
        return cls(pts, None)


def truth_pairs(inputs: ProblemInputs, truth: LineTruth, params: Params):
    """Estimated/true ends and points restricted to the ids the truth covers."""
    ends = params.points[inputs.endpoint_index()] if inputs.segment_ids.size else np.zeros((0, 2, 3))
    pts = params.points[:inputs.n_track_points]
    E, L, X, Y = np.zeros((0, 2, 3)), np.zeros((0, 2, 3)), np.zeros((0, 3)), np.zeros((0, 3))
    if truth.segments is not None:
        known = inputs.segment_ids < len(truth.segments)
        E, L = ends[known], np.asarray(truth.segments, float)[inputs.segment_ids[known]]
    if truth.points is not None:
        known = inputs.track_ids < len(truth.points)
        X, Y = pts[known], np.asarray(truth.points, float)[inputs.track_ids[known]]
    return E, L, X, Y


def truth_errors(inputs: ProblemInputs, params: Params, truth: LineTruth, kind: str = "similarity") -> dict:
    """``{"err3d_lines", "err3d_points"}``: RMS 3D errors after the best ``kind`` alignment (NaN
    where that part is absent)."""
    a = align_to_lines(*truth_pairs(inputs, truth, params), kind=kind)
    return {"err3d_lines": a.rms_lines, "err3d_points": a.rms_points}


@dataclass
class LineSfmOptions:
    """How :func:`reconstruct_segments` runs.

    Attributes
    ----------
    mode : {"turntable", "free"}, one angle per frame (camera known) or a rigid pose per frame.
    projection : {"p1", "p2"}
    max_iterations : int, LM iterations per robust round.
    reject_sigma : float or None, the engine's 3-sigma rejection (None: off).
    depth_check : bool, after ``depth_probe_iterations`` also try the depth-reversed solution and
        keep one by the scan's depth check (:func:`reconstruct.scan.depth.depth_checked_solve`: in
        front of the camera, else the clearly lower cost over the same observations).
    depth_probe_iterations : int
    solver : {"schur", "ceres", "auto"}
    truth_kind : {"similarity", "projective"}, the alignment of the per-iteration 3D error.
    """

    mode: str = "turntable"
    projection: str = "p2"
    max_iterations: int = 50
    reject_sigma: float | None = None
    depth_check: bool = True
    depth_probe_iterations: int = 8
    solver: str = "schur"
    truth_kind: str = "similarity"

    def check(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.projection not in ("p1", "p2"):
            raise ValueError(f"projection must be 'p1' or 'p2', got {self.projection!r}")
        for name in ("max_iterations", "depth_probe_iterations"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if self.truth_kind not in ("similarity", "projective"):
            raise ValueError(f"truth_kind must be 'similarity' or 'projective', got {self.truth_kind!r}")


@dataclass
class LineResult(Outcome):
    """Outcome of :func:`reconstruct_segments`.

    Attributes
    ----------
    status : "ok" or the engine status of a failed solve.
    message : str
    inputs : ProblemInputs
    model : TurntableModel, params : Params (the solution, or the start when the solve failed).
    history : list of dict, per iteration: the engine's entries plus ``perp_px`` (RMS perpendicular
        distance of endpoints, pixels), ``point_px`` (RMS point reprojection error, pixels) and with
        a truth ``err3d_lines`` / ``err3d_points``.
    iterations : int
    rejected : (N,) bool
    reflected : bool, the depth-reversed solution was kept.
    camera : the known camera (its ``source`` and ``image_size`` go to scan.json).
    stages : list with the one stage dict, as :class:`~reconstruct.scan.result.ScanResult`'s
        (``reflection``: the depth check's verdict, None without it).
    """

    status: str
    message: str
    inputs: ProblemInputs
    model: TurntableModel
    params: Params
    history: list = field(default_factory=list)
    iterations: int = 0
    rejected: np.ndarray | None = None
    reflected: bool = False
    camera: Camera | None = None
    stages: list = field(default_factory=list)

    @property
    def usable(self) -> bool:
        return self.status == OK

    def segments_xyz(self) -> np.ndarray:
        """``(S, 2, 3)`` recovered endpoints of every segment (object frame), in ``segment_ids`` order."""
        return self.params.points[self.inputs.endpoint_index()]

    def points_xyz(self) -> np.ndarray:
        """``(n_track_points, 3)`` recovered track points, in ``track_ids`` order."""
        return self.params.points[:self.inputs.n_track_points].copy()

    def perpendicular_rms_px(self) -> float:
        """RMS perpendicular distance (pixels) of the predicted endpoints from their observed lines."""
        return rms(perpendicular_px(self.inputs, self.model.project(self.params)))

    def angles_deg(self) -> np.ndarray | None:
        """``(F,)`` turntable angles in degrees (None for free motion)."""
        return np.degrees(self.params.frames[:, 0]) if self.model.motion == "turntable" else None

    def camera_centres_in_obj(self) -> np.ndarray:
        """``(F, 3)`` camera centre of each frame in the object frame."""
        R, t = self.model.cam_from_object(self.params)
        return -np.einsum("jba,jb->ja", R, t)

    def observations(self) -> dict:
        """The report contract's observations (as ``ScanResult.observations``): ``frame`` (frame
        id), ``point`` (model point index: tracks first, then two per segment), ``uv_observed``,
        ``uv_predicted``, ``rejected``, plus ``is_endpoint``."""
        rejected = np.zeros(len(self.inputs.uv), bool) if self.rejected is None else self.rejected
        return {"frame": self.inputs.frame_ids[self.inputs.iframe], "point": self.inputs.ipoint,
                "uv_observed": self.inputs.uv, "uv_predicted": self.model.project(self.params),
                "rejected": rejected, "is_endpoint": self.inputs.is_endpoint}

    def segment_observations(self) -> dict:
        """Per observed segment, for drawing: ``frame`` (id), ``segment`` (id), ``observed``
        ``(M, 2, 2)`` and ``predicted`` ``(M, 2, 2)`` endpoints in pixels."""
        inp, uv = self.inputs, self.model.project(self.params)
        end = np.flatnonzero(inp.is_endpoint)
        m = end.size // 2
        first, second = end[:m], end[m:]          # uv1 rows, then uv2 rows in the same order
        s = (inp.ipoint[first] - inp.n_track_points) // 2
        rejected = np.zeros(len(inp.uv), bool) if self.rejected is None else self.rejected
        return {"frame": inp.frame_ids[inp.iframe[first]], "segment": inp.segment_ids[s],
                "observed": np.stack([inp.uv[first], inp.uv[second]], axis=1),
                "predicted": np.stack([uv[first], uv[second]], axis=1),
                "rejected": np.stack([rejected[first], rejected[second]], axis=1)}

    def point_observations(self) -> dict:
        """:meth:`observations` of the point tracks only (the report's ``observations`` when the
        segments go in as :meth:`segment_observations`)."""
        pts = ~self.inputs.is_endpoint
        return {k: v[pts] for k, v in self.observations().items() if k != "is_endpoint"}

    def image_errors_px(self) -> np.ndarray:
        """``(n_used,)`` image error (pixels) of each observation not rejected: ``|predicted -
        observed|`` for a point, the distance from its observed line for an endpoint."""
        inp, uv = self.inputs, self.model.project(self.params)
        err = np.linalg.norm(uv - inp.uv, axis=1)
        err[inp.is_endpoint] = np.abs(perpendicular_px(inp, uv))
        return err if self.rejected is None else err[~self.rejected]

    def rms_px(self) -> float:
        """RMS of :meth:`image_errors_px` (the report's ``image_rms_px``)."""
        err = self.image_errors_px()
        return float(np.sqrt(np.mean(err ** 2))) if err.size else float("nan")

    def to_json(self) -> dict:
        """The ``scan.json`` content: the keys of :meth:`ScanResult.to_json
        <reconstruct.scan.result.ScanResult.to_json>` (one schema; ``rms_px`` and
        ``median_error_px`` over :meth:`image_errors_px`; ``point_sigma`` and ``sigma`` null, not
        computed), and the segments' own: ``reflected``, ``perp_rms_px``,
        ``point_rms_px``, ``frame_ids`` and ``segments`` (``xyz1``, ``xyz2`` per segment id)."""
        inp, m, p = self.inputs, self.model, self.params
        out = run_json(self.status, self.message, self.usable,
                       "turntable" if m.motion == "turntable" else "free", False, self.camera,
                       self.iterations, self.history, self.stages, int(self.reflected), "flat")
        out.update(solution_json(m, p, self.camera, per_frame_id(
            inp.frame_ids, angles_deg(m, p), int(inp.frame_ids.max()) + 1)))
        pts = ~inp.is_endpoint
        r = m.project(p)[pts] - inp.uv[pts]
        rejected = np.zeros(len(inp.uv), bool) if self.rejected is None else self.rejected
        X = self.points_xyz()
        err = self.image_errors_px()
        out.update({
            "rms_px": _json_number(self.rms_px()),
            "median_error_px": _json_number(float(np.median(err))) if err.size else None,
            "point_sigma": None, "size": _json_number(float(np.sqrt(np.mean(np.sum(
                (X - X.mean(0)) ** 2, axis=1))))) if len(X) else None, "sigma": None,
            "observations": int(m.n_observations), "rejected": int(rejected.sum()),
            "tracks_with_rejections": int(len(set(inp.track_ids[inp.ipoint[rejected & pts]]))),
            "n_frames": int(m.n_frames), "n_points": int(inp.n_track_points),
            "tracks_dropped": 0, "tracks_rejected": 0,
            "points": [{"track": int(t), "xyz": x.tolist()} for t, x in zip(inp.track_ids, X)],
            # segments add keys
            "reflected": self.reflected,
            "perp_rms_px": _json_number(self.perpendicular_rms_px()),
            "point_rms_px": float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))) if r.size else None,
            "frame_ids": inp.frame_ids.tolist(),
            "segments": [{"segment": int(sid), "xyz1": e[0].tolist(), "xyz2": e[1].tolist()}
                         for sid, e in zip(inp.segment_ids, self.segments_xyz())],
        })
        return out


def _json_number(v):
    """A plain Python value for JSON (``allow_nan=False``): NaN and inf become None."""
    v = v.item() if hasattr(v, "item") else v
    return None if isinstance(v, float) and not np.isfinite(v) else v


def rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(v ** 2))) if v.size else float("nan")


def image_metrics(inputs: ProblemInputs, model: TurntableModel) -> dict:
    """Per-iteration image errors: ``perp_px`` (endpoints) and ``point_px`` (tracks), pixels."""
    pts = ~inputs.is_endpoint

    def point_px(p):
        r = model.project(p)[pts] - inputs.uv[pts]
        return float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))) if r.size else float("nan")

    return {"perp_px": lambda p: rms(perpendicular_px(inputs, model.project(p))), "point_px": point_px}


def reconstruct_segments(inputs: ProblemInputs, camera: Camera, options: LineSfmOptions | None = None,
                         truth: LineTruth | None = None, start: Params | None = None) -> LineResult:
    """Structure and motion from segments (and points) with the camera known.

    Parameters
    ----------
    inputs : ProblemInputs from :func:`segment_problem_inputs`.
    camera : reconstruct.geometry.rig.Camera
    options : LineSfmOptions
    truth : LineTruth or None, adds ``err3d_*`` per iteration.
    start : Params or None, default :func:`flat_start`.

    Returns
    -------
    LineResult with status ``"ok"`` or the engine's status of a failed solve.
    """
    options = LineSfmOptions() if options is None else options
    if not isinstance(options, LineSfmOptions):
        raise ValueError(f"options must be LineSfmOptions, got {type(options).__name__}")
    options.check()
    if not isinstance(inputs, ProblemInputs):
        raise ValueError(f"inputs must be ProblemInputs, got {type(inputs).__name__}")
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be reconstruct.geometry.rig.Camera, got {type(camera).__name__}")
    if inputs.n_frames < 2:
        raise ValueError(f"need observations in at least 2 frames, got {inputs.n_frames}")
    motion = "turntable" if options.mode == "turntable" else "rigid"
    free = build_model(inputs, motion, options.projection)
    p0 = flat_start(inputs, free, camera) if start is None else start.copy()
    model = free.with_masks(*gauge_masks(free, p0))
    metrics = image_metrics(inputs, model)
    if truth is not None:
        metrics["err3d_lines"] = lambda p: truth_errors(inputs, p, truth, options.truth_kind)["err3d_lines"]
        metrics["err3d_points"] = lambda p: truth_errors(inputs, p, truth, options.truth_kind)["err3d_points"]

    def run(x, iterations, reject):
        return solve(model, x, SolveOptions(solver=options.solver, max_iterations=iterations,
                                            reject_sigma=reject, metrics=metrics))

    reflected, verdict = False, None
    if options.depth_check:
        probe, res, verdict = depth_checked_solve(
            model, p0, run, options.depth_probe_iterations, options.max_iterations, options.reject_sigma,
            SolveOptions(reject_sigma=options.reject_sigma), metrics)
        if verdict is None:
            return LineResult(probe.status, probe.message, inputs, model, p0, probe.history, probe.iterations,
                              camera=camera, stages=[stage_summary(model, probe, None)])
        reflected = verdict["reflected"]
        history = probe.history + [dict(h, iteration=h["iteration"] + probe.iterations) for h in res.history[1:]]
        iterations = probe.iterations + res.iterations
    else:
        res = run(p0, options.max_iterations, options.reject_sigma)
        history, iterations = res.history, res.iterations
    status = OK if res.usable else res.status
    return LineResult(status, res.message, inputs, model, res.params, history, iterations,
                      res.rejected, reflected, camera, [stage_summary(model, res, verdict, iterations)])


def stage_summary(model: TurntableModel, res, verdict: dict | None, iterations: int | None = None) -> dict:
    """The stage dict of scan.json's ``stages`` for a solve of ``model`` in one batch."""
    return {"n_frames": int(model.n_frames), "n_points": int(model.n_points),
            "iterations": int(res.iterations if iterations is None else iterations),
            "cost": float(res.cost), "status": res.status,
            "depth_reversed": bool(verdict and verdict["reflected"]),
            "discarded_iterations": int(verdict["discarded_iterations"]) if verdict else 0,
            "reflection": verdict, "superseded": False}
