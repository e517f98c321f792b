"""What a scan returns: :class:`ScanResult`, which keeps its inputs, and its ``scan.json`` (``to_json``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reconstruct.features.tracks import Tracks
from reconstruct.geometry.align import align_affine, align_projective, align_similarity
from reconstruct.geometry.model import TurntableModel
from reconstruct.geometry.problem import Params
from reconstruct.geometry.rig import Camera
from reconstruct.geometry.status import OK, Outcome
from reconstruct.scan.options import SfmOptions


@dataclass
class ScanResult(Outcome):
    """Outcome of :func:`reconstruct`; keeps its inputs so reports need no recomputation.

    Attributes
    ----------
    status : {"ok", "no_parallax", "behind_camera", "ambiguous", "uncertain", or an engine status
        ("failed", "degenerate", ...)}; only "ok" is usable (:func:`usability`).
    message : str
    model : TurntableModel over every observation of the reconstructed points, or None.
    params : Params of ``model``, or None.
    frame_ids : (n_frames,) the frame id of each model frame.
    track_ids : (n_points,) the track id of each model point.
    obs_index : (N_model,) the row of ``tracks`` behind each model observation.
    rejected : (N_model,) bool, rejected by the 3-sigma pass.
    history : list of dict, per iteration over all stages (``stage`` numbers them; ``n_frames`` the
        window), with ``err3d_<kind>`` when the truth is given.
    iterations : int, LM iterations over all stages.
    stages : list of dict, ``n_frames``, ``n_points``, ``iterations``, ``cost``, ``status`` per stage,
        ``reflection``: :func:`reflection_verdict` of a stage with the depth check, else None, and
        ``superseded``: a first window whose depth check was :func:`ambiguous`, solved again
        from the start as part of the next, larger window.
    depth_reversals : int, reflections that lowered the cost and were kept.
    tracks_rejected : int, tracks dropped as a whole (:func:`bad_tracks`).
    angle_start : {"flat", "pairs"}, the start the motion came from (``SfmOptions.angle_start``).
    point_sigma : float, median over the points of ``sqrt(trace C_i)``, ``C_i`` a point's marginal
        covariance at the solution at the noise the residuals show, in scene units
        (:func:`point_sigma_median`); NaN when not computed.
    sigma : dict or None, standard deviations of the reported quantities at the same noise
        (:func:`scan_sigmas`); None without a covariance (``message`` says why).
    size : float, RMS distance of the points from their centroid, scene units.
    tracks, camera, options, truth_points : the inputs.
    """

    status: str
    message: str
    tracks: Tracks
    camera: Camera
    options: SfmOptions
    model: TurntableModel | None = None
    params: Params | None = None
    frame_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    track_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    obs_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    rejected: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    history: list = field(default_factory=list)
    iterations: int = 0
    stages: list = field(default_factory=list)
    depth_reversals: int = 0
    truth_points: np.ndarray | None = None
    tracks_rejected: int = 0
    angle_start: str = "flat"
    point_sigma: float = float("nan")
    size: float = float("nan")
    sigma: dict | None = None

    @property
    def usable(self) -> bool:
        return self.status == OK

    @property
    def points_xyz(self) -> np.ndarray:
        """``(n_points, 3)`` reconstructed points in the object frame."""
        return self.params.points.copy()

    def residuals_px(self) -> np.ndarray:
        """``(N_model, 2)`` predicted minus observed pixels."""
        return self.model.project(self.params) - self.model.uv

    @property
    def rms_px(self) -> float:
        """RMS reprojection error (pixels) over the observations not rejected."""
        r = self.residuals_px()[~self.rejected]
        return float(np.sqrt(np.mean(np.sum(r ** 2, axis=1))))

    def median_error_px(self) -> float:
        """Median reprojection error length (pixels) over the observations not rejected."""
        return float(np.median(np.linalg.norm(self.residuals_px()[~self.rejected], axis=1)))

    def angles_deg(self) -> np.ndarray:
        """Per model frame, degrees (:func:`angles_deg`)."""
        return angles_deg(self.model, self.params)

    def cam_from_object(self):
        """Per model frame ``R (n, 3, 3)``, ``t (n, 3)`` with ``p_in_cam = R p_in_obj + t``."""
        return self.model.cam_from_object(self.params)

    def camera_centres_in_obj(self) -> np.ndarray:
        """``(n_frames, 3)`` camera centre of each model frame in the object frame."""
        R, t = self.cam_from_object()
        return -np.einsum("jba,jb->ja", R, t)

    def alignment_errors(self) -> dict | None:
        """3D RMS after the best similarity, affine and projective transform to the truth, or None."""
        if self.truth_points is None or self.model is None:
            return None
        known, Y = truth_rows(self.track_ids, self.truth_points)
        if known.sum() < 6:   # the projective alignment needs 3 n >= 16 residuals
            return None
        X, Y = self.params.points[known], Y[known]
        return {"similarity": align_similarity(X, Y).rms, "affine": align_affine(X, Y).rms,
                "projective": align_projective(X, Y).rms}

    def observations(self) -> dict:
        """The report contract's observations: ``frame`` and ``point`` (= track id) per
        observation, ``uv_observed``, ``uv_predicted``, ``rejected``."""
        return {"frame": self.frame_ids[self.model.iframe], "point": self.track_ids[self.model.ipoint],
                "uv_observed": self.model.uv, "uv_predicted": self.model.project(self.params),
                "rejected": self.rejected}

    def per_frame_id(self, values) -> list:
        """``values (n_frames,)`` per model frame as a list over the frame ids ``0..max`` of the
        tracks, None for an id without a model frame."""
        return per_frame_id(self.frame_ids, values, int(self.tracks.frame.max()) + 1)

    def to_json(self) -> dict:
        """The ``scan.json`` content (docs/turntable-scan.md), JSON-ready."""
        out = run_json(self.status, self.message, self.usable, self.options.mode,
                       self.options.refine_camera, self.camera, self.iterations, self.history,
                       self.stages, self.depth_reversals, self.angle_start)
        if self.model is None:
            return out
        m, p = self.model, self.params
        out.update(solution_json(m, p, self.camera, self.per_frame_id(self.angles_deg())))
        out.update({
            "rms_px": self.rms_px, "median_error_px": self.median_error_px(),
            "point_sigma": _plain(self.point_sigma), "size": _plain(self.size),
            "sigma": None if self.sigma is None else dict(
                {k: (v if v is None or isinstance(v, dict) else _plain(v) if np.isscalar(v)
                     else [_plain(x) for x in v]) for k, v in self.sigma.items()},
                angles_deg=self.per_frame_id(self.sigma["angles_deg"])),
            "observations": int(m.n_observations), "rejected": int(self.rejected.sum()),
            "tracks_with_rejections": int(len(set(self.track_ids[m.ipoint[self.rejected]]))),
            "n_frames": int(m.n_frames), "n_points": int(m.n_points),
            "tracks_dropped": int(len(np.unique(self.tracks.track)) - m.n_points),
            "tracks_rejected": int(self.tracks_rejected),
            "points": [{"track": int(tid), "xyz": xyz.tolist()}
                       for tid, xyz in zip(self.track_ids, p.points)],
        })
        if m.projection == "opencv":  # a camera P1/P2 cannot hold: its COLMAP model and OpenCV's dist
            out.update(model=m.camera_model, params=m.camera_params(p).tolist(),
                       dist=m.dist_coeffs(p).tolist())
        errors = self.alignment_errors()
        if errors is not None:
            out["err3d"] = errors
        return out


def run_json(status: str, message: str, usable: bool, mode: str, refine_camera: bool, camera: Camera,
             iterations: int, history: list, stages: list, depth_reversals: int, angle_start: str) -> dict:
    """The first keys of every ``scan.json`` (points, segments or both): how the scan ran and its
    verdict (docs/turntable-scan.md)."""
    return {"status": status, "message": message, "usable": usable, "mode": mode,
            "refine_camera": refine_camera, "camera_source": camera.source, "iterations": int(iterations),
            "history": [{k: _plain(v) for k, v in h.items()} for h in history],
            "stages": [{k: ({a: _plain(b) for a, b in v.items()} if isinstance(v, dict) else _plain(v))
                        for k, v in st.items()} for st in stages],
            "depth_reversals": int(depth_reversals), "angle_start": angle_start}


def solution_json(model: TurntableModel, params: Params, camera: Camera, angles_by_id: list) -> dict:
    """The motion and camera keys of every ``scan.json``: ``angles_deg`` (``angles_by_id``, per frame
    id), ``f_px``, ``K``, ``pp``, ``k``, ``q_cam_table``, ``t_cam_table``, ``c``, ``tilt_deg``,
    ``distance``, ``image_size``."""
    m, p = model, params
    K = m.K(p)
    return {"angles_deg": angles_by_id,
            "f_px": m.f_px(p), "K": K.tolist(), "pp": K[:2, 2].tolist(),
            "k": m.dist_coeffs(p)[:2].tolist(), "q_cam_table": m.value(p, "q_cam_table").tolist(),
            "t_cam_table": m.t_cam_table(p).tolist(), "c": m.value(p, "c").tolist(),
            "tilt_deg": m.tilt_deg(p), "distance": m.distance(p),
            "image_size": None if camera.image_size is None else list(camera.image_size)}


def angles_deg(model: TurntableModel, params: Params) -> np.ndarray:
    """``(n_frames,)`` degrees: the turntable angle, or for free motion the signed rotation angle of
    ``R_j`` about the mean rotation axis, unwrapped over the frames."""
    if model.motion == "turntable":
        return np.degrees(params.frames[:, 0])
    rotvec = _rotvecs(model.value(params, "q_j"))
    return np.degrees(np.unwrap(rotvec @ mean_axis(rotvec)))


def per_frame_id(frame_ids: np.ndarray, values, n_ids: int) -> list:
    """``values (n_frames,)``, one per ``frame_ids``, as a list over the frame ids ``0..n_ids-1``
    (JSON-ready), None for an id without a frame."""
    out = [None] * n_ids
    for fid, v in zip(frame_ids, values):
        out[int(fid)] = _plain(v)
    return out


def truth_rows(track_ids: np.ndarray, truth_points: np.ndarray):
    """``(known (n,) bool, points (n, 3))``: the true point of each track id, where there is one
    (id inside ``truth_points`` and a finite row; NaN rows mark tracks without a true point)."""
    inside = track_ids < len(truth_points)
    Y = np.full((track_ids.size, 3), np.nan)
    Y[inside] = truth_points[track_ids[inside]]
    return np.all(np.isfinite(Y), axis=1), Y


def _plain(v):
    """A JSON-ready scalar: numpy scalars as Python ones, NaN and inf as None."""
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def _rotvecs(q: np.ndarray) -> np.ndarray:
    """``(n, 3)`` rotation vectors (radians) of unit quaternions ``(n, 4)``."""
    q = q * np.where(q[:, :1] < 0, -1.0, 1.0)
    s = np.linalg.norm(q[:, 1:], axis=1)
    angle = 2 * np.arctan2(s, q[:, 0])
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0)
    return q[:, 1:] * scale[:, None]


def mean_axis(rotvec: np.ndarray) -> np.ndarray:
    """``(3,)`` unit direction of the sum of ``rotvec (n, 3)``, the free-motion rotation axis the
    angles are measured about; ``+z`` when the sum is zero."""
    axis = np.sum(rotvec, axis=0)
    norm = np.linalg.norm(axis)
    return axis / norm if norm > 0 else np.array([0.0, 0.0, 1.0])
