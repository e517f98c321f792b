"""Starting parameters for the turntable LM problem from the factorisation methods (issue 8).

>>> init = initial_params("tomasi-kanade", tracks, camera, model)       # doctest: +SKIP
>>> init.usable, init.params                                             # doctest: +SKIP

``method`` is one of :data:`METHODS`:

* ``"plane"``: the flat start of section 8 (every point on the constant-depth plane through the
  object origin, motion at rest), as :func:`reconstruct.scan.starts.flat_start` builds it from the
  pieces of :mod:`reconstruct.scan.sfm` (``camera_globals``, ``plane_points``);
* ``"tomasi-kanade"``: weak-perspective point factorisation (``Tracks``);
* ``"quan-kanade"``: line factorisation with affine cameras, upgraded to Euclidean with square
  pixels, endpoints by section XII-B (``Segments``);
* ``"oliensis"``: Oliensis-Werman perspective factorisation of points (``Tracks``) or lines
  (``Segments``) in calibrated coordinates (``K^-1`` applied);
* ``"two-view"``: the essential matrix of frame 0 and its best partner, then every further frame
  by PnP, incremental (:mod:`reconstruct.scan.two_view`), from points (``Tracks``, or a ``(Tracks,
  Segments)`` pair whose segments are triangulated once the views are posed).

Every factorisation gives a structure ``x`` in camera 0's frame and the poses of the other cameras
relative to camera 0, ``x_f = R_f x_0 + b_f``. Camera 0 is then put where the known camera puts
frame 0 (``theta_0 = 0`` or the identity pose), which fixes the object frame. Turntable motion
takes ``theta_j`` from each relative rotation (the best ``Rz`` about the known axis) and
triangulates the structure from the resulting poses, so the turntable's known camera fixes scale
and depth; free motion takes the poses as they are, the free scale set so that the median point
depth in camera 0 equals the depth of the object origin (a negative factor, an exact twin under
perspective, puts the points in front).

Ambiguities resolved before the start is handed over: Tomasi-Kanade and Quan-Kanade structure is
unique only up to the mirror ``diag(1, 1, -1)`` in camera 0 (Necker reversal, ``R_f -> S R_f S``);
both candidates are built and the one with the lower cost after ``probe_iterations`` LM iterations
of the known-camera problem is kept. Quan-Kanade's affine ambiguity is removed by its Euclidean
upgrade and Oliensis-Werman's scale as above.

Tomasi-Kanade takes partial tracks (a track missing from some frames; its rank-3 fit is made on the
observed entries, :func:`reconstruct.scan.factorization.tomasi_kanade.alternate`) when every frame sees
4 tracks; Quan-Kanade partial segments when every frame sees 7 segments and every segment is seen
in 3 frames. Oliensis-Werman needs every feature seen in every frame. Otherwise the status is
``"incomplete"`` and the message names the features and frames missing.

Distortion ``k`` is ignored by the starts (as by the flat start): the LM solve accounts for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reconstruct.engine import SolveOptions, solve
from reconstruct.features.tracks import Segments, Tracks
from reconstruct.geometry.model import TurntableModel
from reconstruct.geometry.problem import Params
from reconstruct.geometry.rig import Camera
from reconstruct.geometry.rotations import quat_from_matrix
from reconstruct.scan import two_view
from reconstruct.geometry.status import DEGENERATE, INCOMPLETE, OK, Outcome
from reconstruct.scan.factorization import oliensis_werman, quan_kanade, tomasi_kanade
from reconstruct.scan.gauge import gauge_masks
from reconstruct.scan.inputs import ProblemInputs, segment_problem_inputs
from reconstruct.scan.starts import camera_globals, flat_start

METHODS = ("plane", "tomasi-kanade", "quan-kanade", "oliensis", "two-view")
# the factorisations that take features missing from some frames, with the features each frame
# must see and the frames each feature must be seen in (Tomasi-Kanade: the 8 unknowns of an affine
# camera, 3 of a point; Quan-Kanade: the paper's 7 lines, and 3 views for a line to constrain the
# cameras)
PARTIAL = {"tomasi-kanade": (4, 2), "quan-kanade": (7, 3)}
_MIRROR = np.diag([1.0, 1.0, -1.0])


@dataclass
class Initialisation(Outcome):
    """A start for the LM solve.

    Attributes
    ----------
    status : str
        ``"ok"``; ``"incomplete"`` (a factorisation needs every feature in every frame, or for
        partial features the counts of :data:`PARTIAL`); or the
        factorisation's own status when it failed (``"degenerate"``, ``"diverged"``, ...).
    message : str
    method : str, one of :data:`METHODS`.
    params : Params of the model passed in, or None when not usable.
    factor_status : str, the factorisation's status (``""`` for ``"plane"``).
    candidates : list of dict
        One per candidate start: ``mirrored`` (bool: the Necker reversal of the factorisation's own
        output) and, when there were two, ``probe_cost`` (cost
        after the probe iterations); the kept one has ``kept = True``.
    probe_iterations : int, LM iterations spent telling the candidates apart (all candidates).
    start_rms_px : float, RMS reprojection error (pixels) of ``params`` over every observation (NaN
        without params): a start far off the data shows here before any solve.
    """

    status: str
    message: str
    method: str
    params: Params | None = None
    factor_status: str = ""
    candidates: list = field(default_factory=list)
    probe_iterations: int = 0
    start_rms_px: float = float("nan")

    @property
    def usable(self) -> bool:
        return self.status == OK


# -- observations ---------------------------------------------------------------------------------

def problem_inputs(features) -> ProblemInputs:
    """The observations of ``features`` (``Tracks`` or ``Segments``) numbered as the engine's model
    is: :func:`reconstruct.scan.inputs.segment_problem_inputs`, whose numbering of tracks equals
    :func:`reconstruct.scan.stages.compact`'s (track ids and frame ids in increasing order, tracks with two
    or more observations)."""
    if isinstance(features, tuple) and len(features) == 2:
        return segment_problem_inputs(segments=features[1], tracks=features[0])
    if isinstance(features, Tracks):
        return segment_problem_inputs(tracks=features)
    if isinstance(features, Segments):
        return segment_problem_inputs(segments=features)
    raise ValueError("tracks must be reconstruct.features.tracks.Tracks or Segments, got "
                     f"{type(features).__name__}")


def check_model(model: TurntableModel, inputs: ProblemInputs) -> None:
    """Raise ``ValueError`` unless ``model`` observes exactly ``inputs`` (same points, frames and
    observation order) with turntable or rigid motion."""
    if not isinstance(model, TurntableModel):
        raise ValueError(f"model must be a TurntableModel, got {type(model).__name__}")
    if model.motion not in ("turntable", "rigid"):
        raise ValueError(f"model motion must be 'turntable' or 'rigid', got {model.motion!r}")
    same = ((model.n_points, model.n_frames) == (inputs.n_points, inputs.n_frames)
            and all(np.array_equal(a, b) for a, b in ((model.ipoint, inputs.ipoint),
                                                       (model.iframe, inputs.iframe),
                                                       (model.uv, inputs.uv))))
    if not same:
        raise ValueError(f"model ({model.n_points} points, {model.n_frames} frames, "
                         f"{model.n_observations} observations) is not built from these tracks "
                         f"({inputs.n_points} points, {inputs.n_frames} frames, "
                         f"{inputs.ipoint.size} observations); build it with "
                         "reconstruct.scan.inputs.build_model(problem_inputs(tracks))")


def observation_grid(model: TurntableModel):
    """Every point's pixel in every frame.

    Returns
    -------
    uv : (n_frames, n_points, 2) array
        Pixels, ``NaN`` where the point is not observed.
    missing : (n_frames, n_points) bool array
    """
    seen = np.zeros((model.n_frames, model.n_points), bool)
    seen[model.iframe, model.ipoint] = True
    uv = np.full((model.n_frames, model.n_points, 2), np.nan)
    uv[model.iframe, model.ipoint] = model.uv
    return uv, ~seen


def _sparse_message(inputs: ProblemInputs, missing: np.ndarray, method: str) -> str:
    """Why ``method`` (in :data:`PARTIAL`) cannot take these partial features, or ``""``."""
    per_frame, per_feature = PARTIAL[method]
    n_t = inputs.n_track_points
    seen = ~missing[:, :n_t] if n_t else ~missing[:, n_t::2]     # one column per feature
    name, ids = ("tracks", inputs.track_ids) if n_t else ("segments", inputs.segment_ids)
    counts, frames = seen.sum(axis=1), seen.sum(axis=0)
    if counts.min() < per_frame:
        bad = np.flatnonzero(counts < per_frame)
        return (f"{method} needs {per_frame} {name} in every frame: frames "
                f"{inputs.frame_ids[bad][:10].tolist()}{' ...' if bad.size > 10 else ''} see "
                f"{counts[bad][:10].tolist()}")
    if frames.min() < per_feature:
        bad = np.flatnonzero(frames < per_feature)
        return (f"{method} needs every one of the {name} in {per_feature} frames: {name} "
                f"{ids[bad][:10].tolist()}{' ...' if bad.size > 10 else ''} are seen in "
                f"{frames[bad][:10].tolist()}")
    return ""


def _missing_message(inputs: ProblemInputs, missing: np.ndarray, method: str) -> str:
    bad_points = np.flatnonzero(missing.any(axis=0))
    bad_frames = np.flatnonzero(missing.any(axis=1))
    n_t = inputs.n_track_points
    tracks = inputs.track_ids[bad_points[bad_points < n_t]]
    segments = inputs.segment_ids[np.unique((bad_points[bad_points >= n_t] - n_t) // 2)]
    what = f"tracks {tracks[:10].tolist()}" if tracks.size else f"segments {segments[:10].tolist()}"
    more = " ..." if max(tracks.size, segments.size) > 10 else ""
    return (f"{method} needs every feature seen in every frame: {what}{more} "
            f"({max(tracks.size, segments.size)} in all) are missing from frames "
            f"{inputs.frame_ids[bad_frames][:10].tolist()}{' ...' if bad_frames.size > 10 else ''}")


# -- relative reconstructions (camera 0's frame) ----------------------------------------------

@dataclass(frozen=True)
class Relative:
    """Structure in camera 0's frame and camera poses relative to it: ``x_f = R[f] x_0 + b[f]``,
    ``R[0] = I``, ``b[0] = 0``; ``x (n_points, 3)``, ``R (n_frames, 3, 3)``, ``b (n_frames, 3)``."""

    x: np.ndarray
    R: np.ndarray
    b: np.ndarray
    mirrored: bool = False


def nearest_scaled_rows(M: np.ndarray):
    """Rotations and scales of weak-perspective camera rows.

    Parameters
    ----------
    M : (n, 2, 3), rows ``s_f [r_1; r_2]`` up to noise.

    Returns
    -------
    R : (n, 3, 3) rotations whose first two rows are the nearest orthonormal pair to ``M[f] / s_f``
        (third row ``r_1 x r_2``), s : (n,) the mean singular value of each ``M[f]``.
    """
    U, sv, Vt = np.linalg.svd(M, full_matrices=False)
    rows = U @ Vt
    R = np.concatenate([rows, np.cross(rows[:, 0], rows[:, 1])[:, None]], axis=1)
    return R, sv.mean(axis=1)


def from_weak_perspective(M: np.ndarray, t_px: np.ndarray, X: np.ndarray, K: np.ndarray,
                          mirrored: bool = False) -> Relative:
    """A perspective relative reconstruction from weak-perspective cameras ``uv = M[f] X + t[f]``.

    The world origin images at ``t[f]`` at depth ``Z_f = f / s_f`` in camera ``f`` (so the scale of
    ``X`` is one image unit per ``f / Z_0`` scene units; free motion rescales later). With
    ``mirrored`` the structure is the Necker reversal ``S X``, ``R_f -> S R_f S``, in camera 0's
    frame.

    Parameters
    ----------
    M : (n, 2, 3) camera rows in pixels per unit, t_px : (n, 2) pixels, X : (P, 3), K : (3, 3).
    """
    R, s = nearest_scaled_rows(M)
    X0 = X @ R[0].T                                   # world axes turned to camera 0's
    R_rel = R @ R[0].T
    if mirrored:
        X0, R_rel = X0 @ _MIRROR, _MIRROR @ R_rel @ _MIRROR
    depth = K[0, 0] / s
    rays = np.linalg.solve(K, np.column_stack([t_px, np.ones(len(t_px))]).T).T
    d = depth[:, None] * rays                        # the world origin in each camera
    x = X0 + d[0]
    b = d - R_rel @ d[0]
    return Relative(x, R_rel, b, mirrored)


def from_perspective(R_cam_ref: np.ndarray, c_cam_in_ref: np.ndarray, X: np.ndarray) -> Relative:
    """Oliensis-Werman's ``x_f = R_f (x_0 - c_f)`` (reference = camera 0: ``R_0 = I``, ``c_0 = 0``)
    as a :class:`Relative`: ``b_f = -R_f c_f``."""
    return Relative(np.array(X, float), np.array(R_cam_ref, float),
                    -np.einsum("fab,fb->fa", R_cam_ref, c_cam_in_ref))


# -- from camera 0's frame to the model's parameters ----------------------------------------------

def triangulate_points(uv: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Linear (DLT) triangulation of points seen in every frame.

    Parameters
    ----------
    uv : (n_frames, n_points, 2) pixels, ``NaN`` where a point is not seen (each point needs two
    frames); R, t : (n_frames, 3, 3), (n_frames, 3), the pose ``p_in_cam = R p + t``; K : (3, 3)
    pinhole matrix (square pixels).

    Returns
    -------
    (n_points, 3) points; coordinates are scaled by ``|t_0|`` inside the solve so that the rows of
    the calibrated system are balanced (Hartley).
    """
    L = np.linalg.norm(t[0])
    P = np.concatenate([R, t[:, :, None] / L], axis=2)                  # (F, 3, 4)
    xy = (uv - K[:2, 2]) / K[0, 0]
    rows = np.concatenate([xy[..., :1] * P[:, None, 2] - P[:, None, 0],
                           xy[..., 1:] * P[:, None, 2] - P[:, None, 1]], axis=0)   # (2F, n, 4)
    rows = np.where(np.isnan(rows), 0.0, rows)      # a frame not seeing a point adds nothing
    X = np.linalg.svd(rows.transpose(1, 0, 2))[2][:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return L * X[:, :3] / X[:, 3:]


def triangulate_segments(segments_px: np.ndarray, R: np.ndarray, t: np.ndarray,
                         K: np.ndarray) -> np.ndarray:
    """3D segments from image segments seen in every frame, poses known.

    Each image line back-projects to a plane; the 3D line is the best rank-2 intersection of the
    planes of the frames that see it. The endpoints of the first frame that sees it are carried onto
    it as in Quan-Kanade's section XII-B: the plane through that camera and the image line
    perpendicular to the segment at the endpoint cuts the 3D line at the endpoint.

    Parameters
    ----------
    segments_px : (n_frames, n_segments, 2, 2) endpoints in pixels, ``NaN`` where a segment is not
        seen (each needs two frames); R, t, K as in :func:`triangulate_points`.

    Returns
    -------
    (n_segments, 2, 3) endpoints.
    """
    L = np.linalg.norm(t[0])
    P = np.concatenate([R, t[:, :, None] / L], axis=2)                  # (F, 3, 4)
    e = np.concatenate([segments_px, np.ones(segments_px.shape[:-1] + (1,))], axis=-1)
    lines = np.cross(e[:, :, 0], e[:, :, 1]) @ K                        # K^T l: calibrated lines
    planes = np.einsum("fsa,fab->sfb", lines, P)
    planes = np.nan_to_num(planes / np.linalg.norm(planes, axis=-1, keepdims=True))   # unseen: 0
    Vt = np.linalg.svd(planes)[2]
    X1, X2 = Vt[:, -2], Vt[:, -1]                                       # (S, 4) spanning the line
    first = np.argmax(~np.isnan(segments_px[..., 0, 0]), axis=0)        # (S,) first frame seeing it
    ends = segments_px[first, np.arange(segments_px.shape[1])]         # (S, 2, 2)
    d = ends[:, 1] - ends[:, 0]
    perp = np.concatenate([np.repeat(d[:, None], 2, axis=1),
                           -np.einsum("sa,sea->se", d, ends)[..., None]], axis=-1)
    cut = np.einsum("sea,ab,sbc->sec", perp, K, P[first])              # (S, 2, 4) planes
    X = (np.einsum("sea,sa->se", cut, X2)[..., None] * X1[:, None]
         - np.einsum("sea,sa->se", cut, X1)[..., None] * X2[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        return L * X[..., :3] / X[..., 3:]


def turntable_angles(R_table: np.ndarray) -> np.ndarray:
    """``(n,)`` angles (radians) of the rotations ``Rz(theta)`` nearest to ``R_table (n, 3, 3)``
    (the rotation about the table's ``z`` axis that best fits each, in least squares)."""
    return np.arctan2(R_table[:, 1, 0] - R_table[:, 0, 1], R_table[:, 0, 0] + R_table[:, 1, 1])


def relative_to_params(rel: Relative, model: TurntableModel, camera: Camera, uv: np.ndarray,
                       n_track_points: int) -> Params:
    """The model's parameters from a relative reconstruction, camera 0 placed where the known camera
    puts frame 0 (``theta_0 = 0`` or the identity pose).

    Turntable motion: ``theta_j`` from ``R_cam_table^T R_j R_cam_table``, structure triangulated
    (points by :func:`triangulate_points`, segment endpoints by :func:`triangulate_segments`).
    Free motion: the poses as given, scaled so that the median depth of the structure in camera 0
    equals that of the object origin.

    Parameters
    ----------
    uv : (n_frames, n_points, 2), every observation (for the turntable triangulation), ``NaN``
        where a point or segment is not seen.
    n_track_points : int, points ``0..n-1`` are tracks, the rest segment endpoints in pairs.
    """
    p0 = camera_globals(model, camera)
    A_all, b_all = model.cam_from_object(p0)
    A0, b0 = A_all[0], b_all[0]
    A = rel.R @ A0
    R_ct, t_ct, c = model.R_cam_table(p0), model.t_cam_table(p0), model.value(p0, "c")
    R_j = np.einsum("ba,fbc->fac", R_ct, A)                            # R_ct^T A_f
    if model.motion == "turntable":
        params = model.with_value(p0, "theta", turntable_angles(R_j))
        R, t = model.cam_from_object(params)
        K = model.K(params)
        points = [triangulate_points(uv[:, :n_track_points], R, t, K)]
        if uv.shape[1] > n_track_points:
            segs = uv[:, n_track_points:].reshape(uv.shape[0], -1, 2, 2)
            points.append(triangulate_segments(segs, R, t, K).reshape(-1, 3))
        params.points[...] = np.concatenate(points)
        return params
    k = b0[2] / np.median(rel.x[:, 2])
    x, b = k * rel.x, rel.R @ b0 + k * rel.b
    params = model.with_value(p0, "q_j", quat_from_matrix(R_j))
    params = model.with_value(params, "t_j", (b - t_ct) @ R_ct + R_j @ c)
    params.points[...] = (x - b0) @ A0
    return params


# -- the factorisations ----------------------------------------------------------------------------

def factorise(method: str, uv: np.ndarray, n_track_points: int, K: np.ndarray):
    """Run one factorisation on complete observations.

    Parameters
    ----------
    method : {"tomasi-kanade", "quan-kanade", "oliensis"}
    uv : (n_frames, n_points, 2) pixels; points ``n_track_points..`` are segment endpoint pairs;
        ``NaN`` where not seen (only for ``method`` in :data:`PARTIAL`, with its counts).
    K : (3, 3) pinhole matrix.

    Returns
    -------
    (status, message, usable, candidates: list of :class:`Relative`)
    """
    F, P = uv.shape[:2]
    has_points, has_segments = n_track_points > 0, P > n_track_points
    segs = uv[:, n_track_points:].reshape(F, -1, 2, 2)
    if has_points and has_segments:
        raise ValueError(f"{method}: give point tracks or segments, not both")
    if method == "tomasi-kanade":
        if not has_points:
            raise ValueError("tomasi-kanade factorises point tracks: give Tracks, not Segments")
        r = tomasi_kanade.tomasi_kanade(uv, camera="weak_perspective")
        cands = [from_weak_perspective(r.M_metric, r.t_image, r.points, K, mirrored)
                 for mirrored in (False, True)]
        return r.status, r.message, r.usable, cands
    if method == "quan-kanade":
        if not has_segments:
            raise ValueError("quan-kanade factorises line segments: give Segments, not Tracks")
        # three views: the paper's linear 7-line x 3-view algorithm (section VIII, the better of
        # its two solutions); the factorisation of section X needs four (with three it is not
        # exact even without noise: 0.2-0.8 px of residual on tests/test_factor_quan_kanade's scene)
        three = F == 3 and not np.isnan(segs).any()
        affine = quan_kanade.quan_kanade_three_views(segs)[0] if three else quan_kanade.quan_kanade(segs)
        rec = quan_kanade.euclidean_upgrade(affine)
        # each segment's endpoints from the first frame that sees it
        first = np.argmax(~np.isnan(segs[..., 0, 0]), axis=0)
        ends = np.stack([quan_kanade.segment_endpoints_3d(rec, segs, view=f)
                         for f in range(F)])[first, np.arange(segs.shape[1])].reshape(-1, 3)
        cams = rec.cameras
        cands = [from_weak_perspective(cams[:, :, :3], cams[:, :, 3], ends, K, mirrored)
                 for mirrored in (False, True)]
        return rec.status, rec.message, rec.usable, cands
    xy = (uv - K[:2, 2]) / K[0, 0]
    if has_points:
        r = oliensis_werman.oliensis_werman(points_xy=xy)
        X = r.points
    else:
        r = oliensis_werman.oliensis_werman(segments_xy=xy[:, n_track_points:].reshape(F, -1, 2, 2))
        X = r.segment_endpoints.reshape(-1, 3)
    return r.status, r.message, r.usable, [from_perspective(r.R_cam_ref, r.c_cam_in_ref, X)]


def rms_px(model: TurntableModel, params: Params) -> float:
    """RMS reprojection error (pixels, not whitened) of ``params`` over every observation."""
    r = model.project(params) - model.uv
    return float(np.sqrt(np.mean(np.sum(r ** 2, axis=1))))


def probe(model: TurntableModel, start: Params, iterations: int):
    """``iterations`` LM iterations of the known-camera problem over ``model``'s observations (masks
    of :func:`reconstruct.scan.gauge.gauge_masks`; ``model`` itself is not changed)."""
    m = model.with_masks(*gauge_masks(model, start))
    return solve(m, start, SolveOptions(max_iterations=iterations, reject_sigma=None))


def initial_params(method: str, tracks, camera: Camera, model: TurntableModel,
                   probe_iterations: int = 5) -> Initialisation:
    """A start for ``model`` from ``method`` (see the module docstring).

    Parameters
    ----------
    method : one of :data:`METHODS`.
    tracks : Tracks (plane, tomasi-kanade, oliensis) or Segments (plane, quan-kanade, oliensis).
    camera : Camera, taken as known (its globals go into the start unchanged).
    model : TurntableModel over the observations of ``tracks`` numbered by :func:`problem_inputs`
        (``reconstruct.scan.inputs.build_model(problem_inputs(tracks), motion, projection)``; for Tracks
        this is also the numbering of ``reconstruct.scan.sfm``), turntable or rigid motion.
    probe_iterations : int >= 1, LM iterations per candidate when a mirror ambiguity is resolved.

    Returns
    -------
    Initialisation
        Status ``"ok"`` with ``params``; ``"incomplete"`` when a feature is missing from a frame
        (Tomasi-Kanade, Quan-Kanade: when the partial features are too few, see
        :data:`PARTIAL`);
        or the factorisation's status when it failed. Bad input raises ``ValueError``.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be reconstruct.geometry.rig.Camera, got {type(camera).__name__}")
    if (not isinstance(probe_iterations, int) or isinstance(probe_iterations, bool)
            or probe_iterations < 1):
        raise ValueError(f"probe_iterations must be an integer >= 1, got {probe_iterations!r}")
    inputs = problem_inputs(tracks)
    check_model(model, inputs)
    if method == "plane":
        start = flat_start(inputs, model, camera)
        return Initialisation(OK, "flat start (section 8)", method, start,
                              start_rms_px=rms_px(model, start))
    if method == "two-view":
        return two_view_start(model, camera, inputs)
    uv, missing = observation_grid(model)
    if missing.any() and method not in PARTIAL:
        return Initialisation(INCOMPLETE, _missing_message(inputs, missing, method), method)
    sparse = _sparse_message(inputs, missing, method) if missing.any() else ""
    if sparse:
        return Initialisation(INCOMPLETE, sparse, method)
    K = model.K(camera_globals(model, camera))
    status, message, usable, candidates = factorise(method, uv, inputs.n_track_points, K)
    if not usable:
        return Initialisation(status, f"{method}: {message}", method, factor_status=status)
    starts = [relative_to_params(c, model, camera, uv, inputs.n_track_points) for c in candidates]
    info = [{"mirrored": c.mirrored} for c in candidates]
    finite = [bool(all(np.all(np.isfinite(a)) for a in (s.points, s.frames))) for s in starts]
    if not any(finite):
        return Initialisation(DEGENERATE, f"{method}: the start has points at infinity "
                              "(triangulation without parallax)", method, factor_status=status)
    best, spent = int(np.argmax(finite)), 0
    if len(starts) > 1:
        costs = []
        for s, ok, d in zip(starts, finite, info):
            res = probe(model, s, probe_iterations) if ok else None
            spent += res.iterations if res is not None else 0
            d["probe_cost"] = float(res.cost) if res is not None and res.usable else float("inf")
            costs.append(d["probe_cost"])
        best = int(np.argmin(costs))
    info[best]["kept"] = True
    mirror = " (mirror image)" if candidates[best].mirrored else ""
    return Initialisation(OK, f"{method}: {message}{mirror}", method, starts[best], status, info,
                          spent, rms_px(model, starts[best]))


def two_view_start(model: TurntableModel, camera: Camera, inputs: ProblemInputs,
                   threshold_px: float = 2.0) -> Initialisation:
    """The ``"two-view"`` start (:mod:`reconstruct.scan.two_view`): poses from the point tracks, then
    every point and segment triangulated from them. ``threshold_px``: the RANSAC tolerance (a few
    times a tracker's noise, below a wrong match's error)."""
    n_t = inputs.n_track_points
    if n_t == 0:
        return Initialisation(INCOMPLETE, "two-view needs point tracks (segments alone give no "
                              "essential matrix): give INPUT tracks, or --init quan-kanade", "two-view")
    uv, _ = observation_grid(model)
    K = model.K(camera_globals(model, camera))
    xy = (uv[:, :n_t] - K[:2, 2]) / K[0, 0]
    status, message, R, b, X, _ = two_view.incremental_poses(xy, threshold_px / K[0, 0])
    if status != OK:
        return Initialisation(status, f"two-view: {message}", "two-view", factor_status=status)
    x = [two_view.fill_unknown(xy, R, b, X)]
    if uv.shape[1] > n_t:
        # triangulate_segments balances by |t_0|: shift the frame off camera 0's centre and back
        d = np.array([0.0, 0.0, 1.0])
        segs = uv[:, n_t:].reshape(uv.shape[0], -1, 2, 2)
        ends = triangulate_segments(segs, R, b - R @ d, K).reshape(-1, 3) - d
        bad = ~np.all(np.isfinite(ends), axis=1)
        ends[bad] = np.median(x[0], axis=0)
        x.append(ends)
    start = relative_to_params(Relative(np.concatenate(x), R, b), model, camera, uv, n_t)
    return Initialisation(OK, f"two-view: {message}", "two-view", start, status,
                          start_rms_px=rms_px(model, start))
