"""Structure and motion from turntable tracks (Szeliski & Kang 1993, sections 8 and 10).

>>> result = reconstruct(tracks, camera, SfmOptions(mode="turntable"))   # doctest: +SKIP

* **Initialisation** (section 8): every point starts on the constant-depth plane through the object
  origin, back-projected from the frame nearest the middle of the first window; turntable angles
  start at 0, free-motion rotations at the identity and translations at zero. No algebraic
  initialisation. With the camera known and steps above ``PAIRS_MIN_STEP_DEG`` the angles start
  instead from the steps between pairs of frames (:func:`~reconstruct.scan.starts.pair_step_angles`), where the flat start
  falls into wrong minima.
* **Modes**: ``turntable`` estimates one angle per frame and the points with the camera known
  (``refine_camera`` also estimates ``q_cam_table``, ``t`` and ``f`` or ``s, eta``, with the
  principal point known); ``free`` estimates a quaternion and a translation per frame (section 8.2),
  ``refine_camera`` then also estimates the focal length (P1).
* **Incremental scheme** (section 8.1): with more frames than ``SfmOptions.batch_max_frames``, over
  more than ``INCREMENTAL_MIN_TOTAL_DEG`` when the pair steps tell, the solve starts on the first
  ``initial_frames`` frames and grows the window by ``growth`` (a fraction of its size) per stage
  (:mod:`reconstruct.scan.stages`); the motion of new frames is extrapolated linearly from the solved ones, and
  points join once they have two observations in the window.
* **Depth reversal** (section 10): after the first stage and at the end, the structure is reflected
  about the constant-depth plane through the object origin in frame 0's camera, the motion mirrored
  to match, and the reflection re-solved; the branch in front of the camera, else the lower cost,
  is kept (:func:`~reconstruct.scan.depth.reflection_verdict`). A first window that cannot tell them apart is solved again
  as part of the next.
* **Usable or not** (:func:`~reconstruct.scan.verdict.usability`): a converged solve is still refused (``behind_camera``,
  ``ambiguous``, ``uncertain``) when the data do not determine it.
* **Robustness**: partial tracks; whole tracks whose RMS residual exceeds 3 robust sigma are
  dropped after each stage (:func:`~reconstruct.scan.stages.bad_tracks`); the engine's per-observation 3-sigma rejection in
  the last stage; optionally the engine's Huber or Cauchy loss (``SfmOptions.loss``); the
  per-iteration history with the 3D error against the truth when given.
* **Uncertainty**: the covariance of the final solve at the noise the residuals show gives the
  points' median standard deviation (``point_sigma``, the ``uncertain`` status) and a standard
  deviation of every reported angle and global (``sigma``, :func:`~reconstruct.scan.sigmas.scan_sigmas`; None for one the
  gauge sets, :func:`~reconstruct.scan.sigmas.gauge_reasons`).
* **Camera estimated** (``refine_camera``): a negative focal length is mapped to its exact
  mirror twin (:func:`~reconstruct.scan.depth.camera_in_front`) and the solution is turned about the axis to the
  ``R_cam_table = Rx(tilt)`` convention (:func:`~reconstruct.scan.depth.turn_to_convention`).

Frames are the distinct ``frame`` ids of the tracks (a frame id without observations has no angle);
points are the tracks with at least two observations. Gauge freedoms are fixed with
:func:`reconstruct.geometry.model.recommended_masks`.

The pieces: options (:mod:`~reconstruct.scan.options`), starts (:mod:`~reconstruct.scan.starts`),
the gauge (:mod:`~reconstruct.scan.gauge`), the staged solve (:mod:`~reconstruct.scan.stages`), the
depth check (:mod:`~reconstruct.scan.depth`), the uncertainty (:mod:`~reconstruct.scan.sigmas`), the
verdict (:mod:`~reconstruct.scan.verdict`) and the result (:mod:`~reconstruct.scan.result`).
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from reconstruct.features.tracks import Tracks
from reconstruct.geometry.problem import Params
from reconstruct.geometry.rig import Camera
from reconstruct.geometry.status import NO_PARALLAX
from reconstruct.scan.depth import ambiguous, turn_to_convention
from reconstruct.scan.options import SfmOptions
from reconstruct.scan.result import ScanResult
from reconstruct.scan.sigmas import covariance_solve, fitted_noise, point_sigma_median, scan_sigmas
from reconstruct.scan.stages import _Problem, _solve_stage, compact
from reconstruct.scan.starts import PAIRS_MIN_STEP_DEG, pair_step_angles
from reconstruct.scan.verdict import usability

#: a scan whose tracks all move less than this many pixels has no usable parallax: every structure
#: explains it (half a pixel is well below any tracker's displacement between 1-degree frames).
MIN_PARALLAX_PX = 0.5
#: the incremental scheme is for a wide range of views (the paper's section 8.1: more than 60 deg);
#: over less, the first windows hold a few degrees and may settle on a wrong depth that later stages
#: keep (measured: free motion, 21 frames over 28 deg, 3D error 38 incremental, 5.2 in one batch)
INCREMENTAL_MIN_TOTAL_DEG = 60.0


def match_tracks(found: Tracks, truth: Tracks, max_dist_px: float = 1.5) -> dict:
    """``{found track id: true track id}`` for found tracks of which a majority of observations
    lie within ``max_dist_px`` of one true track in the same frames (as ``score_tracks`` pairs
    them), e.g. to compare a tracker's reconstruction with the simulator's truth."""
    from scipy.spatial import cKDTree
    nearest = np.full(len(found), -1, np.int64)
    for f in np.unique(found.frame):
        fi, ti = np.flatnonzero(found.frame == f), np.flatnonzero(truth.frame == f)
        if ti.size:
            d, k = cKDTree(truth.uv[ti]).query(found.uv[fi], distance_upper_bound=max_dist_px)
            hit = np.isfinite(d)
            nearest[fi[hit]] = truth.track[ti[k[hit]]]
    out = {}
    for t in np.unique(found.track):
        votes = nearest[found.track == t]
        ids, counts = np.unique(votes[votes >= 0], return_counts=True)
        if ids.size and 2 * counts.max() > votes.size:
            out[int(t)] = int(ids[np.argmax(counts)])
    return out


def max_parallax_px(tracks: Tracks) -> float:
    """Largest extent (bounding-box diagonal, pixels) of any track's observations."""
    if len(tracks) == 0:
        return 0.0
    order = np.argsort(tracks.track, kind="stable")
    t, uv = tracks.track[order], tracks.uv[order]
    starts = np.flatnonzero(np.r_[True, t[1:] != t[:-1]])
    lo = np.minimum.reduceat(uv, starts, axis=0)
    hi = np.maximum.reduceat(uv, starts, axis=0)
    return float(np.max(np.linalg.norm(hi - lo, axis=1)))


def check_tracks(tracks) -> None:
    """Raise ``ValueError`` for tracks that cannot be reconstructed (not Tracks, none, < 3 frames)."""
    if not isinstance(tracks, Tracks):
        raise ValueError(f"tracks must be reconstruct.features.tracks.Tracks, got {type(tracks).__name__}")
    if len(tracks) == 0:
        raise ValueError("there are no tracks (no observations)")
    ids, counts = np.unique(tracks.track, return_counts=True)
    usable = np.isin(tracks.track, ids[counts >= 2])
    n_frames = np.unique(tracks.frame[usable]).size
    if n_frames < 3:
        raise ValueError(f"need tracks over at least three frames, got {n_frames} frame(s) with "
                         "tracks of two or more observations")


def check_start(start, state: "_Problem") -> None:
    """Raise ``ValueError`` unless ``start`` has the layout of the all-frames model of ``state``."""
    if not isinstance(start, Params):
        raise ValueError(f"start must be reconstruct.geometry.problem.Params, got {type(start).__name__}")
    want = state.params
    for name in ("points", "frames", "globals_"):
        a, b = np.asarray(getattr(start, name)), getattr(want, name)
        if a.shape != b.shape or not np.all(np.isfinite(a)):
            raise ValueError(f"start.{name} must be a finite {b.shape} array (the numbering of "
                             f"reconstruct.scan.stages.compact, e.g. reconstruct.scan.initialise.initial_params), "
                             f"got shape {a.shape}")


def reconstruct(tracks: Tracks, camera: Camera, options: SfmOptions | None = None,
                truth_points=None, sqrt_info=None, start: Params | None = None) -> ScanResult:
    """Structure and motion from point tracks.

    Parameters
    ----------
    tracks : Tracks, observations in pixels (``sigma`` per observation if known).
    camera : Camera, the rig (known, or a start when ``options.refine_camera``).
    options : SfmOptions
    truth_points : (n, 3) true object points indexed by track id (NaN rows: none), optional:
        adds the 3D error after alignment to the history and the result.
    sqrt_info : (N, 2, 2) square-root information per row of ``tracks`` (e.g.
        :func:`reconstruct.geometry.model.sqrt_info_line_endpoint` for segment endpoints), optional: replaces
        the isotropic ``sigma`` whitening. ``rms_px`` and ``median_error_px`` stay plain pixels.
    start : Params or None, a start for the model over all frames and points (numbered as
        :func:`compact`; e.g. ``reconstruct.scan.initialise.initial_params``): all frames are then solved
        in one batch from it, without the flat start, the incremental scheme or the depth probe
        (rejection, truth metrics and the result as without).

    Returns
    -------
    ScanResult
        Status ``"ok"``; ``"no_parallax"`` when no track moves ``MIN_PARALLAX_PX``; the engine
        status of a failed solve; or, for a converged one that is not to be trusted,
        ``"behind_camera"``, ``"ambiguous"`` or ``"uncertain"`` (:func:`usability`; the model and
        parameters are then kept for inspection). Bad input raises ``ValueError``.
    """
    options = SfmOptions() if options is None else options
    if not isinstance(options, SfmOptions):
        raise ValueError(f"options must be SfmOptions, got {type(options).__name__}")
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a Camera, got {type(camera).__name__}")
    options.check()
    check_tracks(tracks)
    if truth_points is not None:
        truth_points = np.asarray(truth_points, dtype=float)
        if truth_points.ndim != 2 or truth_points.shape[1] != 3 or np.any(np.isinf(truth_points)):
            raise ValueError(f"truth_points must be an (n, 3) array (NaN rows: no true point), got "
                             f"shape {truth_points.shape}")
    base = ScanResult("", "", tracks, camera, options, truth_points=truth_points)
    parallax = max_parallax_px(tracks)
    if parallax < MIN_PARALLAX_PX:
        base.status = NO_PARALLAX
        base.message = (f"no parallax: no track moves more than {parallax:.3g} px "
                        f"(< {MIN_PARALLAX_PX} px), so the structure is undetermined")
        return base
    if sqrt_info is not None:
        sqrt_info = np.asarray(sqrt_info, dtype=float)
        if sqrt_info.shape != (len(tracks), 2, 2) or not np.all(np.isfinite(sqrt_info)):
            raise ValueError(f"sqrt_info must be a finite ({len(tracks)}, 2, 2) array (one per "
                             f"observation), got shape {sqrt_info.shape}")
    data = compact(tracks, options.sigma_px, sqrt_info)
    state = _Problem(data, camera, options)
    F = state.n_frames
    sizes = [F]
    base.angle_start, theta = "flat", None
    if start is None and options.angle_start != "flat" and not (
            options.angle_start == "auto" and options.refine_camera):
        theta = pair_step_angles(data, camera)
        if theta is not None and (options.angle_start == "pairs" or np.degrees(
                np.median(np.abs(np.diff(theta)))) > PAIRS_MIN_STEP_DEG):
            state.start_angles(theta)
            base.angle_start = "pairs"
    if start is not None:
        check_start(start, state)
        state.params = start.copy()
        state.point_known[:], state.frame_known[:] = True, True
    elif F > options.batch_max_frames and (theta is None or np.degrees(np.ptp(theta)) > INCREMENTAL_MIN_TOTAL_DEG):
        sizes = [min(options.initial_frames, F)]
        while sizes[-1] < F:
            sizes.append(min(F, sizes[-1] + max(1, int(round(options.growth * sizes[-1])))))
    history, stages, reversals, offset = [], [], 0, 0
    bar = tqdm(total=len(sizes), desc="stages", unit="stage", leave=False,
               disable=None if options.progress and len(sizes) > 1 else True)  # None: terminal only
    snapshot, first = state.snapshot(), 0
    try:
        for k, n in enumerate(sizes):
            final = k == len(sizes) - 1
            res, stage_history, model, points, obs, verdict = _solve_stage(
                state, n, options, final, truth_points, k - first,
                start is None and options.depth_check and (k == first or final))
            # an undecided depth in the first window: start again with the next, larger window
            superseded = k == first and not final and ambiguous(verdict)
            flipped = bool(verdict and verdict["reflected"])
            reversals += int(flipped and not superseded)
            for h in stage_history:
                history.append(dict(h, iteration=h["iteration"] + offset, stage=k, n_frames=n))
            offset += res.iterations
            stages.append({"n_frames": int(n), "n_points": int(points.size),
                           "iterations": int(res.iterations),
                           "cost": float(res.cost), "status": res.status, "depth_reversed": flipped,
                           "discarded_iterations": int(verdict["discarded_iterations"]) if verdict else 0,
                           "reflection": verdict, "superseded": superseded})
            bar.update()
            if not res.usable:
                base.status, base.message = res.status, f"stage {k} ({n} frames): {res.message}"
                base.history, base.iterations, base.stages = history, offset, stages
                return base
            if superseded:
                state.restore(snapshot)
                first = k + 1
    finally:
        bar.close()
    # a point the rejection left with fewer than two observations is not determined (it stays where
    # an outlier put it), and with two, after losing some, it cannot be checked (one redundant
    # coordinate: an outlier among them is absorbed): neither is reported, unless it carries the gauge
    n_used = np.bincount(model.ipoint[~res.rejected], minlength=points.size)
    n_rejected = np.bincount(model.ipoint[res.rejected], minlength=points.size)
    keep = (n_used >= 3) | ((n_used == 2) & (n_rejected == 0)) | ~model.point_active.all(axis=1)
    keep_obs = keep[model.ipoint]
    obs, rejected = obs[keep_obs], res.rejected[keep_obs]
    # the final model numbers points in window order; report them in track-id order
    order = np.flatnonzero(keep)[np.argsort(points[keep])]
    pts_sorted = points[order]
    m_final = state.model(np.arange(F), pts_sorted, obs).with_masks(
        model.point_active[order], model.frame_active, model.global_active)
    params = Params(res.params.points[order].copy(), res.params.frames.copy(), res.params.globals_.copy())
    if options.refine_camera and m_final.motion == "turntable":
        params = turn_to_convention(m_final, params)
    behind = int(np.sum(~m_final.in_front(params)))
    # the covariance of the reported solution
    cov = covariance_solve(m_final, params, options.solver)
    noise = fitted_noise(m_final, params, rejected)
    point_sigma = point_sigma_median(cov, noise)
    X = params.points
    size = float(np.sqrt(np.mean(np.sum((X - X.mean(0)) ** 2, axis=1))))
    status, why = usability(stages, behind, point_sigma, size)
    dropped = int((~keep).sum())
    notes = [why] * bool(why) + [res.message] + [
        f"{dropped} points left by the rejection with fewer than three observations are not reported"] * bool(dropped) + [
        f"no standard deviations: {cov.message}"] * (cov.covariance is None)
    return ScanResult(status, "; ".join(notes), tracks, camera,
                     options, m_final, params, data.frame_ids, data.track_ids[pts_sorted], data.rows[obs],
                     rejected.copy(), history, offset, stages, reversals, truth_points,
                     int(state.point_bad.sum()), base.angle_start, point_sigma, size,
                     scan_sigmas(m_final, params, cov, noise))
