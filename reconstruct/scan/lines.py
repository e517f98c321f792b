"""Line segments in the engine (Szeliski & Kang 1993, sections 5 and 8.3).

Each 3D segment is its two endpoints, two ordinary points of the problem. An endpoint observation
is whitened with ``C = c⊥ n nᵀ + c∥ d dᵀ`` (eq. 13-14; ``d`` the observed segment direction, ``n``
its normal) and ``c∥ = C_PAR_RATIO c⊥`` (the paper: ``c∥ < 0.005 c⊥``), so a predicted endpoint
is held firmly across the observed line and only weakly along it, and segments and point tracks
are one kind of residual in one :class:`~reconstruct.geometry.model.TurntableModel`.

>>> inputs = segment_problem_inputs(segments, tracks)                       # doctest: +SKIP
>>> result = reconstruct_segments(inputs, camera, LineSfmOptions("turntable"),
...                               truth=LineTruth(segments=true_ends))        # doctest: +SKIP

Error measures (the paper's figure 13a):

* :func:`perpendicular_px`: the image distance of each predicted endpoint from its observed line;
* :func:`align_to_lines`: the best similarity (or projective transform) taking the estimate to the
  truth, minimising the 3D distance of the recovered endpoints to the *true lines* (an endpoint may
  slide along its line, so distances to the true endpoints would mostly measure the slide) together
  with the 3D distance of recovered points to the true points.

The image side (a line detector and frame-to-frame matching) is :func:`detect_segments` and
:func:`match_segments`; :func:`ply_line_set` / :func:`write_ply_lines` give points and
segments as one PLY with an edge element.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from reconstruct.geometry.align import align_projective, align_similarity, apply_homogeneous
from reconstruct.engine import SolveOptions, solve
from reconstruct.output.export import write_all
from reconstruct.geometry.model import TurntableModel, recommended_masks, sqrt_info_line_endpoint
from reconstruct.geometry.problem import Params
from reconstruct.scan.sfm import Camera, camera_globals, plane_points, reflect_in_depth, scale_component
from reconstruct.features.tracks import Segments, Tracks

#: ``c∥ / c⊥`` of an endpoint observation: the paper requires ``< 0.005``; 0.001 keeps the slide of
#: an endpoint along its line 1000x cheaper than a move across it while still anchoring it weakly.
C_PAR_RATIO = 1e-3
MAX_C_PAR_RATIO = 0.005
MODES = ("turntable", "free")


# -- observations ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ProblemInputs:
    """Point tracks and segment endpoints as the flat observations of one problem.

    Points ``0..n_track_points-1`` are the tracks (in increasing track id), then two points per
    segment (``n_track_points + 2 s`` and ``+ 1`` for the ``s``-th segment id, endpoint ``uv1`` then
    ``uv2``).

    Attributes
    ----------
    ipoint, iframe : (N,) int64 model indices.
    uv : (N, 2) observed pixels (an endpoint observation is the observed endpoint).
    sqrt_info : (N, 2, 2) whitening ``W`` (``I / sigma`` for points, eq. 13-14 for endpoints).
    is_endpoint : (N,) bool, the observation is a segment endpoint.
    normal_uv : (N, 2) unit normal of the observed line (zeros for point observations).
    frame_ids : (F,) the frame id of each model frame.
    track_ids : (n_track_points,) the track id of each track point.
    segment_ids : (S,) the segment id of each segment.
    c_par_ratio : float, ``c∥ / c⊥``.
    """

    ipoint: np.ndarray
    iframe: np.ndarray
    uv: np.ndarray
    sqrt_info: np.ndarray
    is_endpoint: np.ndarray
    normal_uv: np.ndarray
    frame_ids: np.ndarray
    track_ids: np.ndarray
    segment_ids: np.ndarray
    c_par_ratio: float

    @property
    def n_frames(self) -> int:
        return int(self.frame_ids.size)

    @property
    def n_track_points(self) -> int:
        return int(self.track_ids.size)

    @property
    def n_points(self) -> int:
        return self.n_track_points + 2 * int(self.segment_ids.size)

    def endpoint_index(self) -> np.ndarray:
        """``(S, 2)`` model point index of both endpoints of every segment."""
        return self.n_track_points + np.arange(2 * self.segment_ids.size).reshape(-1, 2)


def _ids_with_two(ids: np.ndarray) -> np.ndarray:
    u, counts = np.unique(ids, return_counts=True)
    return u[counts >= 2]


def segment_problem_inputs(segments: Segments | None = None, tracks: Tracks | None = None,
                           sigma_px: float = 1.0, c_par_ratio: float = C_PAR_RATIO) -> ProblemInputs:
    """Observations of segments and (optionally) point tracks for one problem.

    Parameters
    ----------
    segments : Segments or None, ``uv1`` always observes the segment's first endpoint.
    tracks : Tracks or None; their ``sigma`` is used where given.
    sigma_px : float, standard deviation (pixels) of a point coordinate and of an endpoint across
        its line, where the tracks carry none.
    c_par_ratio : float in ``[0, 0.005)``, ``c∥ / c⊥`` for endpoints.

    Returns
    -------
    ProblemInputs
        Segments and tracks seen in fewer than two frames are left out.
    """
    if segments is None and tracks is None:
        raise ValueError("give segments, tracks or both")
    if segments is not None and not isinstance(segments, Segments):
        raise ValueError(f"segments must be reconstruct.features.tracks.Segments, got {type(segments).__name__}")
    if tracks is not None and not isinstance(tracks, Tracks):
        raise ValueError(f"tracks must be reconstruct.features.tracks.Tracks, got {type(tracks).__name__}")
    if not (np.isfinite(sigma_px) and sigma_px > 0):
        raise ValueError(f"sigma_px must be a finite number > 0, got {sigma_px!r}")
    if not (0 <= c_par_ratio < MAX_C_PAR_RATIO):
        raise ValueError(f"c_par_ratio must lie in [0, {MAX_C_PAR_RATIO}) (the paper's c_par < 0.005 "
                         f"c_perp), got {c_par_ratio!r}")
    tracks = Tracks.empty() if tracks is None else tracks
    segments = (Segments(np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 2)))
                if segments is None else segments)
    length = np.linalg.norm(segments.uv2 - segments.uv1, axis=1)
    if np.any(length == 0):
        k = int(np.flatnonzero(length == 0)[0])
        raise ValueError(f"segment {segments.segment[k]} in frame {segments.frame[k]} has zero "
                         "length: its direction (and so its normal) is undefined")
    track_ids = _ids_with_two(tracks.track)
    segment_ids = _ids_with_two(segments.segment)
    t_rows = np.flatnonzero(np.isin(tracks.track, track_ids))
    s_rows = np.flatnonzero(np.isin(segments.segment, segment_ids))
    if t_rows.size + s_rows.size == 0:
        raise ValueError("no track or segment is seen in two or more frames")
    frame_ids = np.unique(np.r_[tracks.frame[t_rows], segments.frame[s_rows]])
    n_t = track_ids.size

    t_sigma = np.full(t_rows.size, float(sigma_px)) if tracks.sigma is None else tracks.sigma[t_rows]
    s_seg = np.searchsorted(segment_ids, segments.segment[s_rows])
    direction = segments.uv2[s_rows] - segments.uv1[s_rows]
    W_end = sqrt_info_line_endpoint(direction, sigma_px ** -2, c_par_ratio * sigma_px ** -2)
    d = direction / np.linalg.norm(direction, axis=1)[:, None]
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1)

    ipoint = np.r_[np.searchsorted(track_ids, tracks.track[t_rows]), n_t + 2 * s_seg, n_t + 2 * s_seg + 1]
    iframe = np.searchsorted(frame_ids, np.r_[tracks.frame[t_rows], segments.frame[s_rows],
                                              segments.frame[s_rows]])
    uv = np.vstack([tracks.uv[t_rows], segments.uv1[s_rows], segments.uv2[s_rows]])
    W = np.concatenate([np.eye(2)[None] / t_sigma[:, None, None], W_end, W_end])
    is_end = np.r_[np.zeros(t_rows.size, bool), np.ones(2 * s_rows.size, bool)]
    normal_uv = np.vstack([np.zeros((t_rows.size, 2)), normal, normal])
    return ProblemInputs(ipoint.astype(np.int64), iframe.astype(np.int64), uv, W, is_end, normal_uv,
                         frame_ids, track_ids, segment_ids, float(c_par_ratio))


def segments_from_point_pairs(tracks: Tracks) -> Segments:
    """The paper's section 8.3 test: successive points ``2s, 2s+1`` joined into segment ``s``,
    observed in the frames where both are seen."""
    if not isinstance(tracks, Tracks):
        raise ValueError(f"tracks must be reconstruct.features.tracks.Tracks, got {type(tracks).__name__}")
    key = {(int(f), int(t)): k for k, (f, t) in enumerate(zip(tracks.frame, tracks.track))}
    rows = [(f, t // 2, k, key[(f, t + 1)]) for (f, t), k in key.items()
            if t % 2 == 0 and (f, t + 1) in key]
    rows.sort()
    if not rows:
        raise ValueError("no frame sees both points of any pair (2s, 2s+1)")
    f, s, a, b = (np.array(c) for c in zip(*rows))
    return Segments(f, s, tracks.uv[a], tracks.uv[b])


def build_model(inputs: ProblemInputs, motion: str = "turntable", projection: str = "p2") -> TurntableModel:
    """The :class:`TurntableModel` over every observation of ``inputs`` (all blocks at defaults)."""
    return TurntableModel(inputs.ipoint, inputs.iframe, inputs.uv, n_points=inputs.n_points,
                          n_frames=inputs.n_frames, motion=motion, projection=projection,
                          sqrt_info=inputs.sqrt_info)


# -- error measures ----------------------------------------------------------------------------------

def perpendicular_px(inputs: ProblemInputs, predicted_uv: np.ndarray) -> np.ndarray:
    """Signed image distance (pixels) of each predicted endpoint from its observed line, ``(n_end,)``
    over the endpoint observations (``inputs.is_endpoint``) in order.

    The observed endpoint lies on the observed line, so the distance is ``n · (u_pred - uv)``.
    """
    predicted_uv = np.asarray(predicted_uv, float)
    if predicted_uv.shape != inputs.uv.shape:
        raise ValueError(f"predicted_uv must have shape {inputs.uv.shape}, got {predicted_uv.shape}")
    e = inputs.is_endpoint
    return np.einsum("nk,nk->n", inputs.normal_uv[e], predicted_uv[e] - inputs.uv[e])


def point_to_line_3d(points: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Components ``(n, 3)`` of ``points (n, 3)`` off the infinite lines through ``ends (n, 2, 3)``
    (the vector from the line to the point, perpendicular to it)."""
    a, b = ends[:, 0], ends[:, 1]
    d = b - a
    d = d / np.linalg.norm(d, axis=1)[:, None]
    v = points - a
    return v - np.einsum("nk,nk->n", v, d)[:, None] * d


@dataclass
class LineAlignment:
    """The best transform of an estimate onto true points and true lines.

    Attributes
    ----------
    kind : {"similarity", "projective"}
    matrix : (4, 4) homogeneous transform from estimate to truth.
    rms_lines : float, RMS 3D distance of the aligned endpoints to their true lines (NaN without
        segments).
    rms_points : float, RMS 3D distance of the aligned points to the true points (NaN without points).
    aligned_points, aligned_ends : (n, 3) and (S, 2, 3), the estimate after the transform.
    """

    kind: str
    matrix: np.ndarray
    rms_lines: float
    rms_points: float
    aligned_points: np.ndarray
    aligned_ends: np.ndarray


def _similarity_matrix(x: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.exp(x[3]) * Rotation.from_rotvec(x[:3]).as_matrix()
    T[:3, 3] = x[4:7]
    return T


def align_to_lines(est_ends, true_ends, est_points=None, true_points=None,
                   kind: str = "similarity") -> LineAlignment:
    """Best similarity or 3D projective transform from the estimate to the truth.

    Minimises the 3D distances of the transformed endpoints to the true (infinite) lines plus, when
    given, of the transformed points to the true points; starts from the endpoint-to-endpoint fit of
    :mod:`reconstruct.geometry.align`.

    Parameters
    ----------
    est_ends, true_ends : (S, 2, 3) estimated and true segment endpoints (S may be 0).
    est_points, true_points : (n, 3) or None, estimated and true points in corresponding order.
    kind : {"similarity", "projective"}
    """
    if kind not in ("similarity", "projective"):
        raise ValueError(f"kind must be 'similarity' or 'projective', got {kind!r}")
    E, L = np.asarray(est_ends, float).reshape(-1, 2, 3), np.asarray(true_ends, float).reshape(-1, 2, 3)
    X = np.zeros((0, 3)) if est_points is None else np.asarray(est_points, float).reshape(-1, 3)
    Y = np.zeros((0, 3)) if true_points is None else np.asarray(true_points, float).reshape(-1, 3)
    if E.shape != L.shape or X.shape != Y.shape:
        raise ValueError(f"estimate and truth must match: ends {E.shape} vs {L.shape}, points "
                         f"{X.shape} vs {Y.shape}")
    allX, allY = np.vstack([X, E.reshape(-1, 3)]), np.vstack([Y, L.reshape(-1, 3)])
    if len(allX) < (3 if kind == "similarity" else 5):
        raise ValueError(f"need at least {3 if kind == 'similarity' else 5} points and endpoints "
                         f"to align, got {len(allX)}")
    line_of = np.repeat(L, 2, axis=0)     # (2S, 2, 3): the true line of every endpoint

    def transform(x, P):
        T = _similarity_matrix(x) if kind == "similarity" else x.reshape(4, 4)
        return apply_homogeneous(T, P)

    def residual(x):
        return np.r_[(transform(x, X) - Y).ravel(),
                     point_to_line_3d(transform(x, E.reshape(-1, 3)), line_of).ravel()]

    if kind == "similarity":
        T0 = align_similarity(allX, allY).matrix
        s = np.cbrt(np.linalg.det(T0[:3, :3]))
        x0 = np.r_[Rotation.from_matrix(T0[:3, :3] / s).as_rotvec(), np.log(s), T0[:3, 3]]
    else:
        x0 = align_projective(allX, allY).matrix.ravel()
    sol = least_squares(residual, x0, method="lm", x_scale="jac")
    T = _similarity_matrix(sol.x) if kind == "similarity" else sol.x.reshape(4, 4) / np.linalg.norm(sol.x)
    Xa = apply_homogeneous(T, X)
    Ea = apply_homogeneous(T, E.reshape(-1, 3))
    d_lines = point_to_line_3d(Ea, line_of)
    rms = lambda r: float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))) if len(r) else float("nan")
    return LineAlignment(kind, T, rms(d_lines), rms(Xa - Y), Xa, Ea.reshape(-1, 2, 3))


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


def _truth_pairs(inputs: ProblemInputs, truth: LineTruth, params: Params):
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
    a = align_to_lines(*_truth_pairs(inputs, truth, params), kind=kind)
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
    depth_check : bool, after ``depth_probe_iterations`` also try the depth-reversed solution
        (:func:`reconstruct.scan.sfm.reflect_in_depth`) and keep the lower cost.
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
class LineResult:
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

    @property
    def usable(self) -> bool:
        return self.status == "ok"

    def segments_xyz(self) -> np.ndarray:
        """``(S, 2, 3)`` recovered endpoints of every segment (object frame), in ``segment_ids`` order."""
        return self.params.points[self.inputs.endpoint_index()]

    def points_xyz(self) -> np.ndarray:
        """``(n_track_points, 3)`` recovered track points, in ``track_ids`` order."""
        return self.params.points[:self.inputs.n_track_points].copy()

    def perpendicular_rms_px(self) -> float:
        """RMS perpendicular distance (pixels) of the predicted endpoints from their observed lines."""
        return _rms1(perpendicular_px(self.inputs, self.model.project(self.params)))

    def angles_deg(self) -> np.ndarray | None:
        """``(F,)`` turntable angles in degrees (None for free motion)."""
        return np.degrees(self.params.frames[:, 0]) if self.model.motion == "turntable" else None

    def camera_centres_in_obj(self) -> np.ndarray:
        """``(F, 3)`` camera centre of each frame in the object frame."""
        R, t = self.model.cam_from_object(self.params)
        return -np.einsum("jba,jb->ja", R, t)

    def observations(self) -> dict:
        """The report contract's observations (as ``SfmResult.observations``): ``frame`` (frame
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

    def rms_px(self) -> float:
        """RMS image error (pixels) over the observations not rejected, one term per observation:
        ``|predicted - observed|`` for a point, the distance from its observed line for an endpoint
        (the report's ``image_rms_px``)."""
        inp, uv = self.inputs, self.model.project(self.params)
        sq = np.sum((uv - inp.uv) ** 2, axis=1)
        e = inp.is_endpoint
        sq[e] = perpendicular_px(inp, uv) ** 2
        used = np.ones(len(sq), bool) if self.rejected is None else ~self.rejected
        return float(np.sqrt(np.mean(sq[used]))) if used.any() else float("nan")

    def to_json(self) -> dict:
        """A JSON-ready summary: status, iterations, image errors (``rms_px`` as :meth:`rms_px`),
        angles (``angles_deg`` per frame id ``0..max``, null for a frame without observations),
        ``c`` (the object-frame point on the rotation axis), points and segments."""
        angles = self.angles_deg()
        if angles is not None:
            by_id = [None] * (int(self.inputs.frame_ids.max()) + 1)
            for fid, a in zip(self.inputs.frame_ids, angles):
                by_id[int(fid)] = float(a)
            angles = by_id
        pts = ~self.inputs.is_endpoint
        r = self.model.project(self.params)[pts] - self.inputs.uv[pts]
        return {"status": self.status, "message": self.message, "usable": self.usable,
                "mode": "turntable" if self.model.motion == "turntable" else "free",
                "iterations": int(self.iterations), "reflected": self.reflected,
                "rms_px": _json_number(self.rms_px()),
                "perp_rms_px": _json_number(self.perpendicular_rms_px()),
                "point_rms_px": float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))) if r.size else None,
                "rejected": int(0 if self.rejected is None else self.rejected.sum()),
                "frame_ids": self.inputs.frame_ids.tolist(),
                "angles_deg": angles, "c": self.model.value(self.params, "c").tolist(),
                "points": [{"track": int(t), "xyz": x.tolist()}
                           for t, x in zip(self.inputs.track_ids, self.points_xyz())],
                "segments": [{"segment": int(sid), "xyz1": e[0].tolist(), "xyz2": e[1].tolist()}
                             for sid, e in zip(self.inputs.segment_ids, self.segments_xyz())],
                "history": [{k: _json_number(v) for k, v in h.items()} for h in self.history]}


def _json_number(v):
    """A plain Python value for JSON (``allow_nan=False``): NaN and inf become None."""
    v = v.item() if hasattr(v, "item") else v
    return None if isinstance(v, float) and not np.isfinite(v) else v


def _rms1(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(v ** 2))) if v.size else float("nan")


def image_metrics(inputs: ProblemInputs, model: TurntableModel) -> dict:
    """Per-iteration image errors: ``perp_px`` (endpoints) and ``point_px`` (tracks), pixels."""
    pts = ~inputs.is_endpoint

    def point_px(p):
        r = model.project(p)[pts] - inputs.uv[pts]
        return float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))) if r.size else float("nan")

    return {"perp_px": lambda p: _rms1(perpendicular_px(inputs, model.project(p))), "point_px": point_px}


def flat_start(inputs: ProblemInputs, model: TurntableModel, camera: Camera) -> Params:
    """The section 8 start: motion at rest (angles 0 / identity poses), every point on the
    constant-depth plane through the object origin, back-projected from its observation nearest
    the middle frame (as :mod:`reconstruct.scan.sfm` does for its first window)."""
    params = camera_globals(model, camera)
    R, t = model.cam_from_object(params)
    fid = inputs.frame_ids[inputs.iframe].astype(float)
    key = np.abs(fid - np.median(inputs.frame_ids))
    order = np.lexsort((key, inputs.ipoint))
    first = np.r_[True, inputs.ipoint[order][1:] != inputs.ipoint[order][:-1]]
    pick = order[first]
    j = inputs.iframe[pick]
    params.points[inputs.ipoint[pick]] = plane_points(inputs.uv[pick], R[j], t[j], model.K(params))
    return params


def gauge_masks(model: TurntableModel, params: Params):
    """Activity masks of the known-camera problem: ``recommended_masks(..., "sfm_known_camera")``
    for the turntable; for rigid motion frame 0's pose and the scale component of point 0
    (:func:`reconstruct.scan.sfm.scale_component`), the other frames' poses free."""
    pa, fa, ga = recommended_masks(model, "sfm_known_camera", params)
    if model.motion == "rigid":
        fa[:] = True
        fa[0] = False
        pa[0, scale_component(model, params)] = False
    return pa, fa, ga


def reconstruct_segments(inputs: ProblemInputs, camera: Camera, options: LineSfmOptions | None = None,
                         truth: LineTruth | None = None, start: Params | None = None) -> LineResult:
    """Structure and motion from segments (and points) with the camera known.

    Parameters
    ----------
    inputs : ProblemInputs from :func:`segment_problem_inputs`.
    camera : reconstruct.scan.sfm.Camera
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
        raise ValueError(f"camera must be reconstruct.scan.sfm.Camera, got {type(camera).__name__}")
    if inputs.n_frames < 2:
        raise ValueError(f"need observations in at least 2 frames, got {inputs.n_frames}")
    motion = "turntable" if options.mode == "turntable" else "rigid"
    model = build_model(inputs, motion, options.projection)
    p0 = flat_start(inputs, model, camera) if start is None else start.copy()
    model.point_active, model.frame_active, model.global_active = gauge_masks(model, p0)
    model.check_layout()
    metrics = image_metrics(inputs, model)
    if truth is not None:
        metrics["err3d_lines"] = lambda p: truth_errors(inputs, p, truth, options.truth_kind)["err3d_lines"]
        metrics["err3d_points"] = lambda p: truth_errors(inputs, p, truth, options.truth_kind)["err3d_points"]

    def run(x, iterations, reject):
        return solve(model, x, SolveOptions(solver=options.solver, max_iterations=iterations,
                                            reject_sigma=reject, metrics=metrics))

    reflected = False
    if options.depth_check:
        probe = run(p0, options.depth_probe_iterations, None)
        if not probe.usable:
            return LineResult(probe.status, probe.message, inputs, model, p0, probe.history, probe.iterations)
        direct = run(probe.params, options.max_iterations, options.reject_sigma)
        flipped = run(reflect_in_depth(model, probe.params), options.max_iterations, options.reject_sigma)
        # the same margin as reconstruct.scan.sfm: keep the reflection only when clearly better
        reflected = bool(flipped.usable and (not direct.usable or flipped.cost < direct.cost - max(
            1e-3 * direct.cost, 1e-8 * model.n_observations)))
        res = flipped if reflected else direct
        history = probe.history + [dict(h, iteration=h["iteration"] + probe.iterations) for h in res.history[1:]]
        iterations = probe.iterations + res.iterations
    else:
        res = run(p0, options.max_iterations, options.reject_sigma)
        history, iterations = res.history, res.iterations
    status = "ok" if res.usable else res.status
    return LineResult(status, res.message, inputs, model, res.params, history, iterations,
                      res.rejected, reflected)


# -- images: detection and matching --------------------------------------------------------------------

#: Image segments shorter than this (pixels) are dropped: below ~15 px the direction of a detected
#: segment is uncertain by several degrees and the turntable's curved rim breaks into such pieces.
MIN_LENGTH_PX = 15.0


def _fit_group(ends: np.ndarray) -> np.ndarray:
    """One segment ``(4,)`` through endpoint sets ``(k, 2)``: the total-least-squares line through
    them, clipped to their extreme projections."""
    m = ends.mean(0)
    _, _, Vt = np.linalg.svd(ends - m)
    d = Vt[0]
    s = (ends - m) @ d
    return np.r_[m + s.min() * d, m + s.max() * d]


def merge_collinear(segs: np.ndarray, angle_deg: float = 3.0, offset_px: float = 5.0,
                    gap_px: float = 6.0) -> np.ndarray:
    """Merge image segments ``(n, 4)`` lying on one line: the two antiparallel edges LSD finds on
    either side of a thin bright wire, and the pieces a crossing splits a line into.

    Two segments join when their directions differ by less than ``angle_deg``, both endpoints of
    each lie within ``offset_px`` of the other's line, and the gap between them along the line is
    below ``gap_px``; joined groups (transitively) are refitted by :func:`_fit_group`.
    """
    n = len(segs)
    parent = np.arange(n)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    a, b = segs[:, :2], segs[:, 2:]
    d = (b - a) / np.linalg.norm(b - a, axis=1)[:, None]
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1)
    cos_max = np.cos(np.radians(angle_deg))
    for i in range(n):
        for j in range(i + 1, n):
            if abs(d[i] @ d[j]) < cos_max:
                continue
            off = max(np.abs((np.r_[[a[j]], [b[j]]] - a[i]) @ nrm[i]).max(),
                      np.abs((np.r_[[a[i]], [b[i]]] - a[j]) @ nrm[j]).max())
            if off > offset_px:
                continue
            si = np.sort([0.0, (b[i] - a[i]) @ d[i]])
            sj = np.sort([(a[j] - a[i]) @ d[i], (b[j] - a[i]) @ d[i]])
            if max(si[0], sj[0]) - min(si[1], sj[1]) < gap_px:
                parent[root(i)] = root(j)
    roots = np.array([root(i) for i in range(n)])
    return np.array([_fit_group(np.vstack([a[roots == r], b[roots == r]])) for r in np.unique(roots)]).reshape(-1, 4)


#: sampling step (pixels) of the profiles across a segment in :func:`ridge_samples`.
RIDGE_STEP_PX = 0.25
#: a ridge sample wider (at half its height) than this times the image's median ridge width is two
#: wires blurred into one (edges that nearly coincide in the image): its peak lies between them.
#: Two 2 px wires (blur 0.7 px) offset by 0.6 px widen the peak by ~25 %; their common peak is
#: then 0.3 px off either wire.
MAX_WIDTH_RATIO = 1.25


def _ridge_peaks(prof: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ridge in each profile ``(n, k)`` sampled at ``offsets (k,)``: the local maximum nearest
    offset 0 that rises above the profile's minimum by at least half its range.

    Returns
    -------
    centre : (n,) its sub-sample offset (the parabola through it and its two neighbours), NaN
        without a ridge.
    width : (n,) its full width at half its height above the profile minimum, in the units of
        ``offsets`` (NaN without a ridge, or where the half height is not crossed on both sides).
    """
    lo = prof.min(axis=1, keepdims=True)
    tall = prof - lo >= 0.5 * (prof.max(axis=1, keepdims=True) - lo)
    inner = prof[:, 1:-1]
    peak = np.zeros(prof.shape, bool)
    peak[:, 1:-1] = (inner >= prof[:, :-2]) & (inner > prof[:, 2:]) & tall[:, 1:-1]
    dist = np.where(peak, np.abs(offsets)[None], np.inf)
    i = np.argmin(dist, axis=1)
    rows = np.arange(len(prof))
    found = np.isfinite(dist[rows, i])
    i = np.clip(i, 1, len(offsets) - 2)
    y0, y1, y2 = prof[rows, i - 1], prof[rows, i], prof[rows, i + 1]
    curv = y0 - 2 * y1 + y2
    step = offsets[1] - offsets[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        shift = np.where(curv < 0, 0.5 * (y0 - y2) / curv, 0.0)
    centre = np.where(found, offsets[i] + shift * step, np.nan)
    width = np.full(len(prof), np.nan)
    for r in np.flatnonzero(found):
        half = 0.5 * (y1[r] + lo[r, 0])
        below = np.flatnonzero(prof[r] < half)
        left, right = below[below < i[r]], below[below > i[r]]
        if left.size and right.size:
            l, h = left[-1], right[0]
            # linear crossings of the half height on either side
            x_l = offsets[l] + step * (half - prof[r, l]) / (prof[r, l + 1] - prof[r, l])
            x_h = offsets[h] - step * (half - prof[r, h]) / (prof[r, h - 1] - prof[r, h])
            width[r] = x_h - x_l
    return centre, width


def ridge_samples(image: np.ndarray, seg: np.ndarray, half_width_px: float = 4.0,
                  n_samples: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Ridge positions across a segment ``(4,)`` on a bright ridge (a thin wire).

    At ``n_samples`` places in the segment's middle 80 % (junctions at the ends bend the
    detector's lines), the intensity profile over ``±half_width_px`` gives the peak nearest the
    segment (:func:`_ridge_peaks`), so that a second wire a few pixels away neither pulls the
    estimate nor mixes into it. Sampling is bilinear in the pixel convention of
    docs/conventions.md (pixel ``(row, col)`` centred at ``(v, u) = (row, col)``).

    Returns
    -------
    points : (n_samples, 2) ridge positions in pixels (NaN where a profile has no ridge).
    width : (n_samples,) full width at half height of each ridge sample, pixels (NaN if unknown).
    """
    from scipy.ndimage import map_coordinates

    a, b = seg[:2], seg[2:]
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([-d[1], d[0]])
    t = 0.1 + 0.8 * (np.arange(n_samples) + 0.5) / n_samples
    offsets = np.arange(-half_width_px, half_width_px + RIDGE_STEP_PX / 2, RIDGE_STEP_PX)
    pts = a + t[:, None, None] * (b - a) + offsets[None, :, None] * n          # (n_samples, k, 2)
    prof = map_coordinates(image.astype(float), [pts[..., 1].ravel(), pts[..., 0].ravel()],
                           order=1, mode="nearest").reshape(pts.shape[:2])
    centre, width = _ridge_peaks(prof, offsets)
    return a + t[:, None] * (b - a) + centre[:, None] * n, width


def fit_ridge(seg: np.ndarray, points: np.ndarray, min_samples: int) -> np.ndarray | None:
    """The segment ``(4,)`` moved onto the total-least-squares line through ridge ``points (k, 2)``
    (NaN rows ignored), refitted without the points more than ``max(0.5 px, 3 robust sigma)`` off
    it (where the nearest peak jumped to another wire); the old endpoints are projected onto it.
    None with fewer than ``min_samples`` points left."""
    a, b = seg[:2], seg[2:]
    need = max(min_samples, 2)

    def tls(pts):
        m = pts.mean(0)
        return m, np.linalg.svd(pts - m)[2]

    c_pts = points[np.all(np.isfinite(points), axis=1)]
    if len(c_pts) < need:
        return None
    m, Vt = tls(c_pts)
    r = (c_pts - m) @ Vt[1]
    c_pts = c_pts[np.abs(r) <= max(0.5, 3 * 1.4826 * np.median(np.abs(r)))]
    if len(c_pts) < need:
        return None
    m, Vt = tls(c_pts)
    d2 = Vt[0] if Vt[0] @ (b - a) > 0 else -Vt[0]
    return np.r_[m + ((a - m) @ d2) * d2, m + ((b - m) @ d2) * d2]


def refine_on_ridge(image: np.ndarray, segs: np.ndarray, n_samples: int = 24,
                    max_width_ratio: float = MAX_WIDTH_RATIO) -> np.ndarray:
    """Least-squares refit of segments ``(n, 4)`` on their bright ridges (thin wires).

    Each segment's ridge samples (:func:`ridge_samples`) wider than ``max_width_ratio`` times the
    median width over all segments of the image (most wires stand alone) are dropped: there two
    wires nearly coincide and the peak lies between them. The rest give the segment's line
    (:func:`fit_ridge`); a segment left with fewer than a third of its samples is dropped.

    Returns
    -------
    (m, 4) refined segments, m <= n.
    """
    samples = [ridge_samples(image, s, n_samples=n_samples) for s in segs]
    widths = np.concatenate([w for _, w in samples]) if samples else np.zeros(0)
    if not np.any(np.isfinite(widths)):
        return np.zeros((0, 4))
    w_max = max_width_ratio * np.nanmedian(widths)
    out = []
    for s, (pts, w) in zip(segs, samples):
        with np.errstate(invalid="ignore"):
            pts = np.where((w <= w_max)[:, None], pts, np.nan)
        fit = fit_ridge(s, pts, n_samples // 3)
        if fit is not None:
            out.append(fit)
    return np.array(out).reshape(-1, 4)


def detect_segments(image: np.ndarray, min_length_px: float = MIN_LENGTH_PX,
                    ridge: bool = False) -> np.ndarray:
    """Line segments of a gray image with OpenCV's line segment detector, merged
    (:func:`merge_collinear`) so a thin wire gives one segment along its centre.

    Parameters
    ----------
    image : (H, W) uint8 gray image.
    min_length_px : float, shorter segments (after merging) are dropped.
    ridge : bool, the lines are thin bright wires (the simulator's lines scenes): refit each on its
        intensity ridge (:func:`refine_on_ridge`); segments without a ridge are dropped.

    Returns
    -------
    (n, 4) segments ``u1, v1, u2, v2`` in pixels.
    """
    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise ValueError(f"image must be a (H, W) uint8 gray image, got shape {image.shape} and dtype {image.dtype}")
    found = cv2.createLineSegmentDetector().detect(image)[0]
    if found is None:
        return np.zeros((0, 4))
    segs = merge_collinear(found.reshape(-1, 4).astype(float))
    segs = segs[np.linalg.norm(segs[:, 2:] - segs[:, :2], axis=1) >= min_length_px]
    if ridge:
        segs = refine_on_ridge(image, segs)
    return segs


#: a detected segment whose pixels differ from the sequence's per-pixel temporal median by less
#: than this many gray levels on average is part of the static scene (the turntable's rim, the
#: background); the simulator's wires are ~200 levels above the background, its noise 2.
STATIC_GRAY = 20.0


def _samples_along(segs: np.ndarray, n: int = 24) -> np.ndarray:
    """``(m, n, 2)`` points evenly along segments ``(m, 4)`` (ends excluded)."""
    s = (np.arange(n) + 0.5) / n
    return segs[:, None, :2] + s[None, :, None] * (segs[:, None, 2:] - segs[:, None, :2])


def detect_sequence(images: list, min_length_px: float = MIN_LENGTH_PX,
                    static_gray: float = STATIC_GRAY, ridge: bool = False) -> list:
    """:func:`detect_segments` in every frame, without the segments of the static scene.

    A turntable sequence has a still background: the per-pixel median over the frames is that
    background, and a segment whose pixels match it (mean absolute difference below
    ``static_gray``) does not turn with the object and is dropped.

    Parameters
    ----------
    images : list of (H, W) uint8 images, or None for a missing frame (at least 3 images).
    min_length_px, ridge : as in :func:`detect_segments`.

    Returns
    -------
    list of (n_j, 4) segment arrays (empty for missing frames), ready for :func:`match_segments`.
    """
    present = [im for im in images if im is not None]
    if len(present) < 3:
        raise ValueError(f"need at least 3 images to tell the still background, got {len(present)}")
    shapes = {np.shape(im) for im in present}
    if len(shapes) != 1:
        raise ValueError(f"all images must have one shape, got {sorted(shapes)}")
    median = np.median(np.stack(present).astype(np.float32), axis=0)
    out = []
    for im in images:
        if im is None:
            out.append(np.zeros((0, 4)))
            continue
        segs = detect_segments(im, min_length_px, ridge)
        pts = np.rint(_samples_along(segs)).astype(int)
        r = np.clip(pts[..., 1], 0, im.shape[0] - 1)
        c = np.clip(pts[..., 0], 0, im.shape[1] - 1)
        change = np.abs(im[r, c].astype(np.float32) - median[r, c]).mean(axis=1)
        out.append(segs[change >= static_gray])
    return out


def match_segments(per_frame: list, max_shift_px: float = 15.0, max_angle_deg: float = 8.0,
                   min_motion_px: float = 0.5, min_frames: int = 3) -> Segments:
    """Track image segments from frame to frame.

    Each frame's segments are matched to the previous frame's by an optimal assignment
    (``scipy.optimize.linear_sum_assignment``) on the distance between midpoints plus the
    perpendicular distance of each midpoint to the other line, gated at ``max_shift_px`` and
    ``max_angle_deg``; a matched segment is oriented like its predecessor (``uv1`` on the same
    end); an unmatched one starts a new segment id. Segments seen in fewer than ``min_frames``
    frames (two frames a few degrees apart leave a segment's depth almost free: on the rendered
    cube such a track ended 127 units off its line), and those whose midpoint never moves more than
    ``min_motion_px`` across their line (the static rim of the turntable, the background), are
    dropped.

    Parameters
    ----------
    per_frame : list of (n_j, 4) arrays, frame ``j``'s segments (an empty array for a frame
        without image).

    Returns
    -------
    Segments with frame ``j`` = list index.
    """
    from scipy.optimize import linear_sum_assignment

    rows, prev, prev_ids, next_id = [], np.zeros((0, 4)), np.zeros(0, int), 0
    for j, segs in enumerate(per_frame):
        segs = np.asarray(segs, float).reshape(-1, 4).copy()
        ids = np.full(len(segs), -1)
        if len(prev) and len(segs):
            mp, ms = (prev[:, :2] + prev[:, 2:]) / 2, (segs[:, :2] + segs[:, 2:]) / 2
            dp = prev[:, 2:] - prev[:, :2]
            dp /= np.linalg.norm(dp, axis=1)[:, None]
            ds = segs[:, 2:] - segs[:, :2]
            ds /= np.linalg.norm(ds, axis=1)[:, None]
            cos = np.abs(dp @ ds.T)
            diff = ms[None] - mp[:, None]
            perp = np.abs(diff[..., 0] * dp[:, None, 1] - diff[..., 1] * dp[:, None, 0])
            cost = np.linalg.norm(diff, axis=2) + perp
            bad = (cos < np.cos(np.radians(max_angle_deg))) | (np.linalg.norm(diff, axis=2) > max_shift_px)
            cost[bad] = 1e6
            r, c = linear_sum_assignment(cost)
            for i, k in zip(r, c):
                if cost[i, k] < 1e6:
                    ids[k] = prev_ids[i]
                    if dp[i] @ ds[k] < 0:
                        segs[k] = np.r_[segs[k, 2:], segs[k, :2]]
        for k in np.flatnonzero(ids < 0):
            ids[k], next_id = next_id, next_id + 1
        rows += [(j, int(i), *s) for i, s in zip(ids, segs)]
        if len(segs):
            prev, prev_ids = segs, ids
    if not rows:
        raise ValueError("no segments in any frame")
    arr = np.array(rows, float)
    seg_id = arr[:, 1].astype(int)
    keep = np.zeros(len(arr), bool)
    for sid in np.unique(seg_id):
        sel = np.flatnonzero(seg_id == sid)
        if sel.size < max(min_frames, 2):
            continue
        e = arr[sel, 2:]
        d0 = (e[0, 2:] - e[0, :2]) / np.linalg.norm(e[0, 2:] - e[0, :2])
        mid = (e[:, :2] + e[:, 2:]) / 2 - e[0, :2]
        # motion across the line: the extent along it varies with the detector's splits
        moved = np.max(np.abs(mid[:, 0] * d0[1] - mid[:, 1] * d0[0]))
        keep[sel] = moved > min_motion_px
    arr = arr[keep]
    return Segments(arr[:, 0].astype(int), arr[:, 1].astype(int), arr[:, 2:4], arr[:, 4:6])


def label_with_truth(segments: Segments, true_ends_px: np.ndarray, max_offset_px: float = 3.0) -> dict:
    """Which true segment each detected segment id follows, for error measures: the true segment
    whose projected lines (``true_ends_px (F, m, 2, 2)``) are nearest to the detection's endpoints
    over all the frames of its track (mean perpendicular distance, below ``max_offset_px``), among
    those whose extent holds the detection's midpoint in every frame. All frames, not the first:
    edges that coincide in one frame's image part in the next, and a track that starts on the
    common line follows one of them.

    Returns
    -------
    dict segment id -> true segment index (ids without a match are left out).
    """
    out = {}
    for sid in np.unique(segments.segment):
        rows = np.flatnonzero(segments.segment == sid)
        ends = np.stack([segments.uv1[rows], segments.uv2[rows]], axis=1)          # (k, 2, 2)
        t = true_ends_px[segments.frame[rows]]                                      # (k, m, 2, 2)
        d = t[:, :, 1] - t[:, :, 0]
        length = np.linalg.norm(d, axis=2)
        d = d / length[..., None]
        n = np.stack([-d[..., 1], d[..., 0]], axis=2)
        off = ends[:, None] - t[:, :, :1]                                           # (k, m, 2, 2)
        dist = np.abs(np.einsum("kmc,kmec->kme", n, off)).mean(axis=2)
        # the detection's midpoint must fall within the true segment's extent
        along = np.einsum("kmc,kmc->km", ends.mean(1)[:, None] - t[:, :, 0], d)
        dist[(along < 0) | (along > length)] = np.inf
        mean = dist.mean(axis=0)
        best = int(np.argmin(mean))
        if mean[best] < max_offset_px:
            out[int(sid)] = best
    return out


# -- export ------------------------------------------------------------------------------------------

def ply_line_set(points_xyz=None, segments_xyz=None) -> str:
    """Points and segments as one ASCII PLY: vertices (the points, then both endpoints of every
    segment) and an ``edge`` element ``vertex1 vertex2`` per segment (the PLY line set that
    MeshLab, CloudCompare and Open3D read; trimesh reads the vertices).

    Parameters
    ----------
    points_xyz : (n, 3) or None.
    segments_xyz : (S, 2, 3) or None.

    Returns
    -------
    str, the file's text.
    """
    P = np.zeros((0, 3)) if points_xyz is None else np.asarray(points_xyz, float).reshape(-1, 3)
    S = np.zeros((0, 2, 3)) if segments_xyz is None else np.asarray(segments_xyz, float)
    if S.ndim != 3 or S.shape[1:] != (2, 3):
        raise ValueError(f"segments_xyz must have shape (S, 2, 3), got {S.shape}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(S))):
        raise ValueError("points_xyz and segments_xyz must be finite")
    V = np.vstack([P, S.reshape(-1, 3)])
    edges = len(P) + np.arange(2 * len(S)).reshape(-1, 2)
    lines = ["ply", "format ascii 1.0", f"element vertex {len(V)}", "property float x",
             "property float y", "property float z", f"element edge {len(edges)}",
             "property int vertex1", "property int vertex2", "end_header"]
    lines += [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in V]
    lines += [f"{a} {b}" for a, b in edges]
    return "\n".join(lines) + "\n"


def write_ply_lines(path, points_xyz=None, segments_xyz=None) -> None:
    """Write :func:`ply_line_set` to ``path`` atomically (the exports' :func:`write_all`)."""
    path = Path(path)
    write_all(path.parent, {path.name: ply_line_set(points_xyz, segments_xyz)})
