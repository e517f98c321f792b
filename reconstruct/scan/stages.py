"""The staged solve of a scan (section 8.1): the observations compacted to model indices, the running
estimate over all frames and points, and one stage = one window solved (with the depth check)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruct.engine import solve
from reconstruct.engine.api import robust_sigma
from reconstruct.features.tracks import Tracks
from reconstruct.geometry.align import align_affine, align_projective, align_similarity
from reconstruct.geometry.model import TurntableModel, sqrt_info_point
from reconstruct.geometry.problem import Params
from reconstruct.geometry.rig import Camera
from reconstruct.geometry.rotations import quat_from_matrix, quat_from_rotvec, quat_to_matrix
from reconstruct.scan.depth import camera_in_front, depth_checked_solve
from reconstruct.scan.gauge import gauge_masks
from reconstruct.scan.options import SfmOptions
from reconstruct.scan.result import _rotvecs, truth_rows
from reconstruct.scan.starts import camera_globals, plane_points


@dataclass(frozen=True)
class _Data:
    """Tracks compacted to model indices: frames ``0..F-1``, points ``0..P-1`` (tracks with two or
    more observations), and the rows of the tracks behind each observation."""

    frame_ids: np.ndarray     # (F,) frame id per compact frame
    track_ids: np.ndarray     # (P,) track id per compact point
    iframe: np.ndarray        # (N,)
    ipoint: np.ndarray        # (N,)
    uv: np.ndarray            # (N, 2)
    sqrt_info: np.ndarray     # (N, 2, 2) square-root information (whitening) per observation
    rows: np.ndarray          # (N,) row in the tracks


def compact(tracks: Tracks, sigma_px: float, sqrt_info: np.ndarray | None = None) -> _Data:
    """Drop tracks with fewer than two observations and number frames and points compactly.

    The whitening of each observation is ``sqrt_info`` (one ``(2, 2)`` per row of ``tracks``) when
    given, else ``I / sigma`` with the tracks' ``sigma`` or ``sigma_px``."""
    ids, counts = np.unique(tracks.track, return_counts=True)
    keep = np.isin(tracks.track, ids[counts >= 2])
    rows = np.flatnonzero(keep)
    frame_ids, iframe = np.unique(tracks.frame[rows], return_inverse=True)
    track_ids, ipoint = np.unique(tracks.track[rows], return_inverse=True)
    if sqrt_info is None:
        sigma = np.full(rows.size, float(sigma_px)) if tracks.sigma is None else tracks.sigma[rows]
        W = sqrt_info_point(sigma)
    else:
        W = np.asarray(sqrt_info, dtype=float)[rows]
    return _Data(frame_ids, track_ids, iframe.astype(np.int64), ipoint.astype(np.int64),
                 tracks.uv[rows], W, rows)


class _Problem:
    """The whole reconstruction state over compact frames and points, and the stage models."""

    def __init__(self, data: _Data, camera: Camera, options: SfmOptions):
        self.data, self.camera, self.options = data, camera, options
        self.motion = "turntable" if options.mode == "turntable" else "rigid"
        self.projection = ("opencv" if camera.intrinsics is not None
                           else "p1" if (options.mode == "free" and options.refine_camera)
                           else options.projection)
        self.camera_model = camera.camera_model if camera.intrinsics is not None else None
        self.n_frames, self.n_points = data.frame_ids.size, data.track_ids.size
        full = self.model(np.arange(self.n_frames), np.arange(self.n_points),
                          np.arange(data.iframe.size))
        self.params = camera_globals(full, camera)          # the running estimate, all frames/points
        self.point_known = np.zeros(self.n_points, bool)
        self.point_bad = np.zeros(self.n_points, bool)      # tracks rejected as a whole
        self.frame_known = np.zeros(self.n_frames, bool)

    def model(self, frames: np.ndarray, points: np.ndarray, obs: np.ndarray) -> TurntableModel:
        """A model over observations ``obs`` with frames and points renumbered by position in
        ``frames`` and ``points`` (sorted compact indices)."""
        d = self.data
        return TurntableModel(np.searchsorted(points, d.ipoint[obs]), np.searchsorted(frames, d.iframe[obs]),
                              d.uv[obs], n_points=points.size, n_frames=frames.size, motion=self.motion,
                              projection=self.projection, camera_model=self.camera_model,
                              sqrt_info=d.sqrt_info[obs])

    def window(self, n: int):
        """Frames ``0..n-1``, the points with two or more observations among them, and those
        observations; points already estimated come first (point 0 may carry the gauge)."""
        d = self.data
        in_frames = d.iframe < n
        counts = np.bincount(d.ipoint[in_frames], minlength=self.n_points)
        points = np.flatnonzero((counts >= 2) & ~self.point_bad)
        order = np.argsort(~self.point_known[points], kind="stable")
        points = points[order]
        obs = np.flatnonzero(in_frames & np.isin(d.ipoint, points))
        return np.arange(n), points, obs

    def stage_model(self, frames, points, obs):
        """The stage model (points in ``points`` order) with gauge-free masks, and its start."""
        d = self.data
        rank = np.empty(self.n_points, np.int64)
        rank[points] = np.arange(points.size)
        m = TurntableModel(rank[d.ipoint[obs]], d.iframe[obs], d.uv[obs], n_points=points.size,
                           n_frames=frames.size, motion=self.motion, projection=self.projection,
                           camera_model=self.camera_model, sqrt_info=d.sqrt_info[obs])
        p0 = Params(self.params.points[points].copy(), self.params.frames[frames].copy(),
                    self.params.globals_.copy())
        return m.with_masks(*gauge_masks(m, p0, self.options.refine_camera, self.options.refine_intrinsics)), p0

    def snapshot(self) -> tuple:
        """Copies of the running estimate and its flags, for :meth:`restore`."""
        return (self.params.copy(), self.point_known.copy(), self.point_bad.copy(), self.frame_known.copy())

    def restore(self, snapshot: tuple) -> None:
        params, point_known, point_bad, frame_known = snapshot
        self.params = params.copy()
        self.point_known[:], self.point_bad[:], self.frame_known[:] = point_known, point_bad, frame_known

    def start_angles(self, theta: np.ndarray) -> None:
        """Start every frame at the turntable angle ``theta (F,)`` radians (free motion:
        ``q_j = Rz(theta_j)``, ``t_j = 0``) and mark the motion known, so that no stage
        extrapolates it."""
        if self.motion == "turntable":
            self.params.frames[:, 0] = theta
        else:
            self.params.frames[:, :4] = quat_from_rotvec(np.outer(theta, [0.0, 0.0, 1.0]))
            self.params.frames[:, 4:] = 0.0
        self.frame_known[:] = True

    def start_frames(self, frames: np.ndarray) -> None:
        """Extrapolate the motion of the frames not yet estimated linearly from the estimated ones."""
        new = frames[~self.frame_known[frames]]
        known = np.flatnonzero(self.frame_known)
        if new.size == 0 or known.size < 2:
            return
        fid = self.data.frame_ids.astype(float)
        a, b = known[-2], known[-1]
        if self.motion == "turntable":
            use = known[-4:]
            slope, icpt = np.polyfit(fid[use], self.params.frames[use, 0], 1)
            self.params.frames[new, 0] = icpt + slope * fid[new]
            return
        q = self.params.frames[:, :4]
        R_a, R_b = quat_to_matrix(q[a]), quat_to_matrix(q[b])
        rate = _rotvecs(quat_from_matrix(R_b @ R_a.T)[None])[0] / (fid[b] - fid[a])
        t_rate = (self.params.frames[b, 4:] - self.params.frames[a, 4:]) / (fid[b] - fid[a])
        for j in new:
            dt = fid[j] - fid[b]
            self.params.frames[j, :4] = quat_from_matrix(quat_to_matrix(quat_from_rotvec(rate * dt)) @ R_b)
            self.params.frames[j, 4:] = self.params.frames[b, 4:] + t_rate * dt

    def start_points(self, frames: np.ndarray, points: np.ndarray, reference: float | None) -> None:
        """Put the points not yet estimated on the constant-depth plane, back-projected from their
        observation nearest the ``reference`` frame id (None: their first observation)."""
        new = points[~self.point_known[points]]
        if new.size == 0:
            return
        d = self.data
        full = self.model(np.arange(self.n_frames), np.arange(self.n_points), np.arange(d.iframe.size))
        R, t = full.cam_from_object(self.params)
        K = full.K(self.params)
        obs = np.flatnonzero(np.isin(d.ipoint, new) & (d.iframe <= frames[-1]))
        fid = d.frame_ids[d.iframe[obs]].astype(float)
        key = fid if reference is None else np.abs(fid - reference)
        order = np.lexsort((key, d.ipoint[obs]))
        obs = obs[order]
        first = np.r_[True, d.ipoint[obs][1:] != d.ipoint[obs][:-1]]
        pick = obs[first]
        j = d.iframe[pick]
        self.params.points[d.ipoint[pick]] = plane_points(d.uv[pick], R[j], t[j], K)

    def metrics(self, points: np.ndarray, truth_points: np.ndarray | None) -> dict:
        """Per-iteration 3D errors of the stage's points against the truth."""
        if truth_points is None:
            return {}
        known, Y_all = truth_rows(self.data.track_ids[points], truth_points)
        if known.sum() < 6:   # the projective alignment needs 3 n >= 16 residuals
            return {}
        Y = Y_all[known]
        fns = {"similarity": align_similarity, "affine": align_affine, "projective": align_projective}
        return {f"err3d_{kind}": (lambda p, fn=fns[kind]: fn(p.points[known], Y).rms)
                for kind in self.options.truth_metrics}


def bad_tracks(model: TurntableModel, result, reject_sigma: float) -> np.ndarray:
    """``(n_points,)`` bool: tracks whose RMS whitened residual per coordinate (over the
    observations in use) exceeds ``reject_sigma`` robust standard deviations.

    The engine's 3-sigma pass rejects observations one per point and round, which cannot remove a
    track that follows the wrong thing all along (a corner sliding on a silhouette, a static
    background feature): those are removed as a whole here. The robust sigma is the engine's
    (median residual norm over the chi median), so half the tracks may be bad.
    """
    r = model.evaluate(result.params, jacobians=False).residuals
    used = ~result.rejected
    sq = np.einsum("nk,nk->n", r, r)
    sigma = robust_sigma(np.sqrt(sq[used]), model.residual_dim)
    n_obs = np.bincount(model.ipoint[used], minlength=model.n_points)
    ms = np.bincount(model.ipoint[used], sq[used], model.n_points) / np.maximum(n_obs, 1) / model.residual_dim
    return np.sqrt(ms) > reject_sigma * sigma


def _solve_stage(state: _Problem, n: int, options: SfmOptions, final: bool, truth_points,
                 stage_index: int, depth_check: bool):
    """One stage: solve the window of the first ``n`` frames and write the estimate back into
    ``state``.

    With ``depth_check`` the solve first runs ``options.depth_probe_iterations``; from there it
    continues both as it is and reflected in depth (:func:`reflect_in_depth`) and keeps one by
    :func:`reflection_verdict`. The probe matters: on the 1° sphere test with free motion some starts head for the
    depth-reversed solution along a long, nearly flat valley (err3d still 40 after 100 iterations),
    while the reflection of the probe converges in 10-30. With ``options.reject_sigma`` whole
    tracks that :func:`bad_tracks` flags are dropped and the window solved again (at most
    ``options.track_rejection_rounds`` times).

    Returns
    -------
    (engine result, history, model, points, obs, verdict): ``verdict`` is
    :func:`reflection_verdict`'s dict plus ``discarded_iterations``, or None without the check.
    """
    history, reflected, verdict, offset = [], False, None, 0
    for attempt in range(options.track_rejection_rounds + 1):
        frames, points, obs = state.window(n)
        state.start_frames(frames)
        state.start_points(frames, points,
                           None if stage_index else float(np.median(state.data.frame_ids[frames])))
        model, p0 = state.stage_model(frames, points, obs)
        metrics = state.metrics(points, truth_points)

        def run(start, iterations, reject):
            res = solve(model, start, options.solve_options(max_iterations=iterations, reject_sigma=reject,
                                                            metrics=metrics, progress=options.progress and final))
            if options.refine_camera and res.usable:
                res.params = camera_in_front(model, res.params)
            return res

        iterations = options.max_iterations if final else options.stage_iterations
        reject = options.reject_sigma if final else None
        if depth_check and attempt == 0:
            probe, res, verdict = depth_checked_solve(model, p0, run, options.depth_probe_iterations,
                                                      iterations, reject,
                                                      options.solve_options(reject_sigma=reject), metrics)
            if verdict is not None:
                reflected = verdict["reflected"]
                history += [dict(h, iteration=h["iteration"] + offset) for h in probe.history]
                offset += probe.iterations
        else:
            res = run(p0, iterations, reject)
        history += [dict(h, iteration=h["iteration"] + offset, reflected=reflected, track_round=attempt)
                    for h in res.history]
        offset += res.iterations
        if not res.usable:
            break
        state.params.points[points] = res.params.points
        state.params.frames[frames] = res.params.frames
        state.params.globals_[...] = res.params.globals_
        state.point_known[points] = True
        state.frame_known[frames] = True
        if options.reject_sigma is None or attempt == options.track_rejection_rounds:
            break
        bad = bad_tracks(model, res, options.reject_sigma)
        if not bad.any() or bad.sum() > points.size - 5:
            break
        state.point_bad[points[bad]] = True
    res.iterations = offset
    return res, history, model, points, obs, verdict
