"""Camera calibration from a dot grid: the known-structure special case of the engine.

Szeliski & Kang (1993), section 7: the grid's dot centres ``p_i`` are known (fixed), the camera and
the motion are estimated with eq. 4 and the Levenberg-Marquardt engine.

Pipeline (:func:`calibrate`):

1. Observations (:func:`observe_images`): dots detected and labelled in every image
   (:mod:`calib.detect`, :mod:`calib.grid`), one ``(rows*cols, 2)`` array per image, NaN where a dot
   (or the whole grid) is missing.
2. Initialisation (:func:`initial_values`): the least-squares homography of every used frame; the
   focal length from the homographies' orthogonality constraints with the principal point at its
   start value (Zhang's constraints with one unknown ``1/f^2``); the pose of every frame from its
   homography. On a turntable the first used frame fixes the angle gauge (``theta = 0``, so
   ``R_cam_table`` is its rotation), the angles come from the frame-to-frame rotations about the
   table axis and ``c_xy, t`` from one linear least-squares fit over all frames.
3. The solve (:func:`solve_pass`): :class:`reconstruct.geometry.model.TurntableModel` with the points fixed,
   turntable motion (``t_j = 0``, ``R_j = Rz(theta_j)``) or free motion (a 6-dof pose per frame),
   P1 or P2, the principal point and ``k1, k2`` optional, ``c_z`` inactive (``c`` inactive for
   one frame), then the paper's 3-sigma rejection pass and the covariance.
4. Eccentricity bias (:func:`eccentricity_bias_px`): a detector measures the centre of each dot's
   image ellipse, not the image of the dot's centre. From the fitted pose of every frame the
   ellipse centre of each dot's circle is predicted in closed form (:func:`calib.detect.
   perspective_bias_px`), the measured centres are corrected by the predicted difference and the
   calibration is solved again, until the correction changes by less than a tolerance.

Every estimated quantity gets a standard deviation from the covariance of the active parameters,
scaled by the estimated noise ``sigma_hat`` (the observations are whitened with 1 px):
:func:`derived_sigmas`. Conventions (frames, pixels, ``tilt_deg``, ``distance``) are those of
docs/conventions.md and match the simulator's truth.json.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2 as chi2_dist

from calib.detect import perspective_bias_px
from calib.finders import find_in_images
from calib.grid import REJECTED, GridLabels, fit_homography, local_spacing_px, off_homography, track_images
from calib.target import DotGrid
from reconstruct.geometry import cameras
from reconstruct.engine import Result, SolveOptions, solve
from reconstruct.engine.loss import LOSSES
from reconstruct.geometry.model import TurntableModel, dense_jacobian, recommended_masks
from reconstruct.geometry.problem import Params, block_slices
from reconstruct.geometry.rotations import quat_from_matrix, rz, tilt_deg_of_quat
from reconstruct.geometry.status import MIRRORED, TOO_FEW_FRAMES, USABLE, Outcome
from reconstruct.geometry.uncertainty import Gradient, derived_sigmas

#: command-line projection names -> the model's (P2 = "scaled": s, eta; P1 = "pinhole": f, t_z)
PROJECTIONS = {"scaled": "p2", "pinhole": "p1"}
#: command-line motion names -> the model's
MOTIONS = {"turntable": "turntable", "free": "rigid"}
DISTORTIONS = ("none", "k1", "k1k2")

#: a labelling whose homography residual exceeds this fraction of the smallest dot spacing is a
#: wrong one: a right one fits to noise plus lens distortion (BoofCV photos: < 0.1), a wrong one to
#: about a whole spacing.
MAX_LABEL_RMS_FRACTION = 0.2
#: below this turntable span (degrees) the offset c is not separable from t: start it at zero.
MIN_SPAN_FOR_C_DEG = 5.0


@dataclass
class CalibrationOptions:
    """What to estimate and how.

    Attributes
    ----------
    projection : {"scaled", "pinhole"}
        P2 (``s, eta``; eq. 6) or P1 (``f, t_z``; eq. 5).
    motion : {"turntable", "free"}
        One angle per frame about the table axis, or a 6-dof pose per frame (hand-held grid).
    estimate_pp : bool
        Estimate the principal point (else it stays at ``pp_px``). Free motion only: a flat grid
        turning on a turntable stays parallel to itself, every view has the same vanishing line and
        so the same two constraints on the camera (one view's worth), which fix ``f`` with the
        principal point known but not ``f`` and the principal point together.
    pp_px : (2,) or None
        Start (or fixed) principal point; None = the image centre ``((W-1)/2, (H-1)/2)``.
    distortion : {"none", "k1", "k1k2"}
        Radial distortion coefficients to estimate (OpenCV's ``k1, k2``).
    correct_bias : bool
        Correct the eccentricity bias of the dot centres, iterated with the calibration.
    max_bias_passes : int
        Solves at most, counting the first (uncorrected) one.
    bias_tolerance_px : float
        Stop iterating when the correction changes by less than this (max over dots), pixels.
    reject_sigma : float or None
        The paper's rejection threshold in estimated standard deviations (None: no rejection).
    loss : {"none", "huber", "cauchy"}
        The engine's robust loss in every solve (:class:`reconstruct.engine.SolveOptions`).
    loss_scale_px : float
        Where the loss starts to bend, pixels (the observations are whitened with 1 px).
    screen_labels : bool
        Leave out of every solve the labelled dots off their frame's robust homography
        (:func:`calib.grid.off_homography`); False leaves the outliers to the solver's defences.
    max_iterations : int
        LM iterations per robust round.
    min_frames : int
        Fewer frames with the grid found make the result ``"too_few_frames"``.
    f_init_px : float or None
        Start focal length; None = from the homographies.
    solver : {"schur", "ceres", "auto"}
        The engine's solver; ``schur`` (default, no per-observation Python callbacks) and ``ceres``
        reach the same estimate and covariance.
    metrics : dict name -> callable(model, params) -> float
        Extra per-iteration traces for the history (e.g. an error against a known truth).
    camera_model : str or None
        COLMAP's name of a camera model (any case: ``SIMPLE_PINHOLE``, ``PINHOLE``,
        ``SIMPLE_RADIAL``, ``RADIAL``, ``OPENCV``, ``FULL_OPENCV``; :mod:`reconstruct.geometry.cameras`)
        to estimate with OpenCV's projection instead of P1/P2 (``projection``, ``estimate_pp`` and
        ``distortion`` then do not apply). What the sequence cannot determine is found from the
        information matrix and held (:func:`unobservable`): on a turntable ``cy`` and the aspect
        (``fy`` tied to ``fx``).
    fix : tuple of str
        Parameters of ``camera_model`` held at their start values (``fx = fy =`` the homographies'
        focal length, the image centre, no distortion).
    cross_validate : bool
        Calibrate the two halves of the frames (alternate frames) apart and compare their
        intrinsics with their predicted standard deviations (:func:`cross_validation`).
    """

    projection: str = "scaled"
    motion: str = "turntable"
    estimate_pp: bool = False
    pp_px: tuple | None = None
    distortion: str = "none"
    correct_bias: bool = True
    max_bias_passes: int = 5
    bias_tolerance_px: float = 1e-3
    reject_sigma: float | None = 3.0
    loss: str = "none"
    loss_scale_px: float = 1.0
    screen_labels: bool = True
    max_iterations: int = 100
    min_frames: int = 1
    f_init_px: float | None = None
    solver: str = "schur"
    metrics: dict = field(default_factory=dict)
    camera_model: str | None = None
    fix: tuple = ()
    cross_validate: bool = True

    def check(self) -> None:
        """Raise ``ValueError`` naming the first option out of range."""
        if self.projection not in PROJECTIONS:
            raise ValueError(f"projection must be one of {tuple(PROJECTIONS)}, got {self.projection!r}")
        if self.motion not in MOTIONS:
            raise ValueError(f"motion must be one of {tuple(MOTIONS)}, got {self.motion!r}")
        if self.distortion not in DISTORTIONS:
            raise ValueError(f"distortion must be one of {DISTORTIONS}, got {self.distortion!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if not (np.isfinite(self.loss_scale_px) and self.loss_scale_px > 0):
            raise ValueError(f"loss_scale_px must be > 0, got {self.loss_scale_px!r}")
        for name in ("max_bias_passes", "max_iterations", "min_frames"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if not (np.isfinite(self.bias_tolerance_px) and self.bias_tolerance_px > 0):
            raise ValueError(f"bias_tolerance_px must be > 0, got {self.bias_tolerance_px!r}")
        if self.camera_model is not None:
            self.camera_model = cameras.check_model(self.camera_model)
            names = cameras.CAMERA_MODELS[self.camera_model]
            unknown = [n for n in self.fix if n not in names]
            if unknown:
                raise ValueError(f"fix: {', '.join(map(str, unknown))} not a parameter of "
                                 f"{self.camera_model} ({', '.join(names)})")
            if self.estimate_pp or self.distortion != "none":
                raise ValueError("with a camera model the model says what is estimated: give fix "
                                 "(--fix) instead of estimate_pp / distortion")
        elif self.fix:
            raise ValueError("fix names parameters of a camera model: give camera_model (--model) too")
        if self.estimate_pp and self.motion == "turntable":
            raise ValueError("the principal point can be estimated only with free motion (a "
                             "hand-held grid): on a turntable the flat grid stays parallel to itself "
                             "and the principal point is not observable")
        if self.f_init_px is not None and not (np.isfinite(self.f_init_px) and self.f_init_px > 0):
            raise ValueError(f"f_init_px must be None or a focal length > 0 px, got {self.f_init_px!r}")
        if self.pp_px is not None and (np.shape(self.pp_px) != (2,)
                                       or not np.all(np.isfinite(self.pp_px))):
            raise ValueError(f"pp_px must be None or two finite pixels (cx, cy), got {self.pp_px!r}")


@dataclass
class GridObservations:
    """The labelled dots of a sequence of images.

    Attributes
    ----------
    target : DotGrid
    image_size : (W, H) pixels.
    uv : (n_images, rows*cols, 2) measured dot centres, pixels; NaN where not seen.
    status : list of str, per image: ``"found"``, ``"tracked"``, ``"relabelled"`` or why not.
    image_paths : list of str or None, per image.
    labels, dots : per-image :class:`calib.grid.GridLabels` and :class:`calib.detect.Dots`, or None
        (observations not from images, e.g. the simulator's exact centroids).
    """

    target: DotGrid
    image_size: tuple
    uv: np.ndarray
    status: list
    image_paths: list | None = None
    labels: list | None = None
    dots: list | None = None

    def __post_init__(self):
        self.uv = np.asarray(self.uv, float)
        n = self.target.n_dots
        if self.uv.ndim != 3 or self.uv.shape[1:] != (n, 2):
            raise ValueError(f"uv must have shape (n_images, {n}, 2) for a {self.target.rows}x"
                             f"{self.target.cols} grid, got {self.uv.shape}")
        if np.any(np.isinf(self.uv)):
            raise ValueError("uv must be finite or NaN (missing)")
        if len(self.status) != self.uv.shape[0]:
            raise ValueError(f"status needs one entry per image ({self.uv.shape[0]}), got {len(self.status)}")
        size = tuple(int(v) for v in self.image_size)
        if len(size) != 2 or min(size) < 1:
            raise ValueError(f"image_size must be (W, H) positive pixels, got {self.image_size!r}")
        self.image_size = size

    @property
    def n_images(self) -> int:
        return int(self.uv.shape[0])

    def frames_found(self, min_dots: int = 4) -> np.ndarray:
        """Indices of the images with at least ``min_dots`` labelled dots."""
        return np.flatnonzero(np.sum(np.isfinite(self.uv[:, :, 0]), axis=1) >= min_dots)


# -- observations from images -------------------------------------------------------------------------

def plausible(labels: GridLabels, target: DotGrid) -> bool:
    """A labelling whose homography fits its dots to a small fraction of the dot spacing."""
    return labels.found and labels.rms_px <= MAX_LABEL_RMS_FRACTION * float(
        np.min(local_spacing_px(labels.H_img_obj, target)))


def observe_images(images, target: DotGrid, *, radius_range_px=(2.0, 40.0), image_paths=None,
                   progress=None, motion=None) -> GridObservations:
    """Detect, label and track the grid in a sequence of images.

    Each image is searched near the dots predicted from the last good frames (the paper's tracking
    neighbourhood, :class:`calib.grid.GridTracker`), and whole when that fails; a labelling that does
    not fit one homography (:func:`plausible`) is refused (:func:`calib.grid.track_images` with
    ``plausible``). With ``motion="turntable"`` a frame that is no turntable
    turn of the last good one (a frame of another sequence) is rejected, its status saying why;
    if that rejects most of the sequence, the first frame is the odd one and the sequence is tracked
    again without it (:func:`calib.grid.without_a_foreign_first_frame`).

    Parameters
    ----------
    images : sequence of (H, W) or (H, W, 3) arrays, all the same size.
    target : DotGrid
    radius_range_px : (lo, hi) dot radii to look for, pixels.
    image_paths : optional list of str, kept in the result.
    progress : optional wrapper of the image iterator (e.g. tqdm).
    motion : {None, "turntable", "free"}
        ``"turntable"`` checks every frame against the last good one; None or ``"free"`` does not.

    Returns
    -------
    GridObservations
    """
    images = list(images)
    if not images:
        raise ValueError("no images given")
    size = images[0].shape[:2]
    for j, im in enumerate(images):
        if im.shape[:2] != size:
            raise ValueError(f"image {j} is {im.shape[1]}x{im.shape[0]} pixels, image 0 is "
                             f"{size[1]}x{size[0]}: all images must have one size")
    if motion not in (None, *MOTIONS):
        raise ValueError(f"motion must be None or one of {tuple(MOTIONS)}, got {motion!r}")
    if target.kind != "dots":  # chessboard, ChArUco, circle grids: OpenCV's finders (calib.finders)
        uv, status = find_in_images(images, target, progress=progress)
        return GridObservations(target, (size[1], size[0]), uv, status, image_paths)

    all_labels, all_dots = track_images(images, target, radius_range_px=radius_range_px,
                                        plausible=lambda labels: plausible(labels, target),
                                        progress=progress, turntable=motion == "turntable")
    uv = np.array([lab.uv if lab.found else np.full((target.n_dots, 2), np.nan) for lab in all_labels])
    return GridObservations(target, (size[1], size[0]), uv, [lab.status for lab in all_labels],
                            image_paths, all_labels, all_dots)


# -- initialisation -------------------------------------------------------------------------------------

def focal_from_homographies(H_list, pp_px) -> float | None:
    """Focal length (pixels) from plane homographies with a known principal point and square pixels.

    With ``H' = T H`` (``T`` moves the principal point to the origin), ``H' ~ diag(f, f, 1) [r1 r2 t]``
    and ``w = 1/f^2`` the orthogonality constraints are linear in ``w``:
    ``(h11 h12 + h21 h22) w + h31 h32 = 0`` and ``(h11^2 + h21^2 - h12^2 - h22^2) w + h31^2 - h32^2 = 0``.
    ``w`` is their least-squares solution over every homography (each scaled to unit norm).

    Returns None when ``w <= 0`` (no perspective information: a fronto-parallel or near-affine view).
    """
    T = np.array([[1.0, 0.0, -pp_px[0]], [0.0, 1.0, -pp_px[1]], [0.0, 0.0, 1.0]])
    a, b = [], []
    for H in H_list:
        Hp = T @ np.asarray(H, float)
        Hp = Hp / np.linalg.norm(Hp)
        h1, h2 = Hp[:, 0], Hp[:, 1]
        a += [h1[0] * h2[0] + h1[1] * h2[1], h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2]
        b += [h1[2] * h2[2], h1[2] ** 2 - h2[2] ** 2]
    a, b = np.array(a), np.array(b)
    if not np.any(a):
        return None
    w = -float(a @ b) / float(a @ a)
    return 1.0 / np.sqrt(w) if w > 0 else None


def pose_from_homography(H_img_obj, K):
    """Camera pose ``(R_cam_obj (3, 3), t_cam_obj (3,))`` of the plane ``z = 0`` from
    ``H ~ K [r1 r2 t]``, the rotation made orthonormal (nearest in Frobenius norm), ``t_z > 0``."""
    M = np.linalg.solve(np.asarray(K, float), np.asarray(H_img_obj, float))
    lam = 2.0 / (np.linalg.norm(M[:, 0]) + np.linalg.norm(M[:, 1]))
    if M[2, 2] * lam < 0:
        lam = -lam
    r1, r2 = lam * M[:, 0], lam * M[:, 1]
    U, _, Vt = np.linalg.svd(np.column_stack([r1, r2, np.cross(r1, r2)]))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return R, lam * M[:, 2]


def turntable_from_poses(R_cam_obj, t_cam_obj):
    """Turntable parameters from per-frame poses, the first frame at ``theta = 0``.

    ``R_cam_obj[j] = R_cam_table Rz(theta_j)`` and ``t_cam_obj[j] = t - R_cam_table Rz(theta_j) c``
    with ``c_z = 0``: ``R_cam_table = R_cam_obj[0]``, ``theta_j`` the rotation of
    ``R_cam_obj[0]^T R_cam_obj[j]`` about z (unwrapped along the sequence), and ``(t, c_xy)`` the
    linear least-squares solution over all frames (``c = 0`` when the angles span less than
    :data:`MIN_SPAN_FOR_C_DEG`, where ``c`` and ``t`` cannot be told apart).

    Parameters
    ----------
    R_cam_obj : (F, 3, 3); t_cam_obj : (F, 3).

    Returns
    -------
    theta (F,) radians, R_cam_table (3, 3), c (3,), t (3,).
    """
    R_cam_table = R_cam_obj[0]
    rel = np.einsum("ba,jbc->jac", R_cam_table, R_cam_obj)
    theta = np.unwrap(np.arctan2(rel[:, 1, 0] - rel[:, 0, 1], rel[:, 0, 0] + rel[:, 1, 1]))
    theta -= theta[0]
    c = np.zeros(3)
    if np.degrees(np.ptp(theta)) < MIN_SPAN_FOR_C_DEG:
        return theta, R_cam_table, c, np.mean(t_cam_obj, axis=0)
    A = np.zeros((3 * len(theta), 5))
    A[:, :3] = np.tile(np.eye(3), (len(theta), 1))
    A[:, 3:] = -np.einsum("ab,jbc->jac", R_cam_table, rz(theta))[:, :, :2].reshape(-1, 2)
    sol, *_ = np.linalg.lstsq(A, t_cam_obj.reshape(-1), rcond=None)
    c[:2] = sol[3:]
    return theta, R_cam_table, c, sol[:3]


def initial_values(obs: GridObservations, frames: np.ndarray, options: CalibrationOptions) -> dict:
    """Start values of the P1 model (named blocks) for the images ``frames``: see the module notes.

    Returns a dict with ``theta`` (turntable) or ``q_j, t_j`` (free), ``q_cam_table``, ``c``,
    ``t``, ``f``, ``pp``, ``k``, and ``f_source`` ("homographies", "option" or "fallback").
    """
    W, H = obs.image_size
    pp = np.array(options.pp_px if options.pp_px is not None else ((W - 1) / 2.0, (H - 1) / 2.0))
    obj_xy = obs.target.points_in_obj()[:, :2]
    homographies = []
    for j in frames:
        ok = np.isfinite(obs.uv[j, :, 0])
        Hj = fit_homography(obj_xy[ok], obs.uv[j, ok])
        if Hj is None:
            raise ValueError(f"frame {j}: the labelled dots give no homography")
        homographies.append(Hj)
    f_source = "option"
    f = options.f_init_px
    if f is None:
        f, f_source = focal_from_homographies(homographies, pp), "homographies"
        if f is None:
            # no perspective information: a 50-degree field of view across the larger side
            f, f_source = max(W, H) / (2.0 * np.tan(np.radians(25.0))), "fallback"
    K = np.array([[f, 0.0, pp[0]], [0.0, f, pp[1]], [0.0, 0.0, 1.0]])
    poses = [pose_from_homography(Hj, K) for Hj in homographies]
    R_co = np.array([p[0] for p in poses])
    t_co = np.array([p[1] for p in poses])
    values = {"f": f, "pp": pp, "k": np.zeros(2), "f_source": f_source}
    if options.motion == "turntable":
        theta, R_ct, c, t = turntable_from_poses(R_co, t_co)
        if len(frames) == 1:
            c = np.zeros(3)
        values.update(theta=theta, q_cam_table=quat_from_matrix(R_ct), c=c, t=t)
    else:
        # the frame poses carry the camera; the globals hold frame 0's depth so P2 has an eta
        t = np.array([0.0, 0.0, t_co[0, 2]])
        values.update(q_j=quat_from_matrix(R_co), t_j=t_co - t, q_cam_table=np.array([1.0, 0, 0, 0]),
                      c=np.zeros(3), t=t)
    return values


# -- the model -------------------------------------------------------------------------------------------

def build_model(ipoint, iframe, uv, points_in_obj, n_frames: int, options: CalibrationOptions,
                values: dict, sigma_px: float = 1.0, fixed=()):
    """The calibration model and start parameters for the known ``points_in_obj (n, 3)``: fixed, gauge fixed as in
    :func:`reconstruct.geometry.model.recommended_masks`, principal point and distortion as optioned.

    ``values`` are P1 start values (:func:`initial_values`); P2 gets them converted
    (``s = f / t_z``, ``eta = 1 / t_z``), a camera model too (``fx = fy = f``, no distortion).
    With a camera model the parameters ``options.fix`` and ``fixed`` are inactive (``fy`` in
    ``fixed``, from :func:`unobservable`: tied to ``fx``).
    """
    motion = MOTIONS[options.motion]
    n_points = len(points_in_obj)
    p1 = TurntableModel(ipoint, iframe, uv, n_points=n_points, n_frames=n_frames, motion=motion,
                        projection="p1", sigma_px=sigma_px)
    names = ("theta",) if motion == "turntable" else ("q_j", "t_j")
    params = p1.initial_params(points_in_obj, **{k: values[k] for k in names + ("q_cam_table", "c", "t", "f", "pp", "k")})
    if options.camera_model is not None:
        model, params = p1.to_projection(params, "opencv", options.camera_model)
    else:
        model, params = p1.to_projection(params, PROJECTIONS[options.projection])
    point_active, frame_active, global_active = recommended_masks(model, "calibration", params)
    sl = block_slices(model.global_blocks)
    if options.camera_model is None:
        global_active[sl["pp"]] = options.estimate_pp
        global_active[sl["k"]] = [options.distortion in ("k1", "k1k2"), options.distortion == "k1k2"]
    for name in (*options.fix, *fixed):
        if not (name == "fy" and name in fixed):
            global_active[sl[name]] = False
    model = TurntableModel(ipoint, iframe, uv, n_points=n_points, n_frames=n_frames, motion=motion,
                           projection=model.projection, camera_model=model.camera_model,
                           sigma_px=sigma_px, point_active=point_active,
                           frame_active=frame_active, global_active=global_active)
    if "fy" in fixed:  # unobservable aspect: fy tied to fx
        model, params = model.with_square_pixels(params)
    return model, params


#: the order in which :func:`unobservable` holds parameters fixed, first the ones with the best
#: prior (no rational, higher-order or tangential distortion; then the image centre), the focal
#: lengths last
FIX_FIRST = ("k6", "k5", "k4", "k3", "p2", "p1", "k2", "k1", "k", "cy", "cx", "fy", "fx", "f")
#: a direction of the camera parameters whose information, relative to what it would be with every
#: other parameter known, is below this is one the sequence cannot determine. The flat grid on a
#: turntable gives ~1e-13 (an exact degeneracy, rounding), a hand-held grid of 6+ views > 1e-3;
#: measured in tests/test_calib_models.py and bench/calibration.py models.
UNOBSERVABLE_RTOL = 1e-8


def intrinsic_information(model: TurntableModel, params: Params):
    """Information of the active camera-model parameters: with the poses marginalised out (the
    Schur complement of ``J^T J``) and with every other parameter known (their block of ``J^T J``).

    Returns ``(S (k, k), alone (k, k), names (k,))``.
    """
    J = dense_jacobian(model, params)
    sl = block_slices(model.global_blocks)
    names = [n for n in model.camera_param_names if model.global_active[sl[n]][0]]
    k = len(names)  # the camera-model blocks are the last globals, size 1 each
    info = J.T @ J
    alone = info[-k:, -k:]
    if k == info.shape[0]:
        return alone, alone, names
    cross = info[:-k, -k:]
    return alone - cross.T @ np.linalg.lstsq(info[:-k, :-k], cross, rcond=1e-14)[0], alone, names


def unobservable(model: TurntableModel, params: Params, rtol: float = UNOBSERVABLE_RTOL) -> list:
    """The camera-model parameters a sequence cannot determine, to hold.

    From the information ``S`` of the active camera parameters with the poses marginalised out
    (:func:`intrinsic_information`), scaled to unit diagonal by the information each would have
    with all the others known: an eigenvalue below ``rtol`` is a combination the data leave free
    (a flat grid turning on a table: ``cy``, and the aspect ``fy / fx`` with the tilt). Of the
    parameters in its eigenvector (component > 0.2 of the largest), the first in
    :data:`FIX_FIRST` is held and the check repeated: ``fy`` (or ``fx``) by tying ``fy`` to ``fx``
    (square pixels, :meth:`TurntableModel.with_square_pixels`), any other at its start value.
    ``model`` is left as it was.

    Returns the names, in the order they were held (``"fy"`` for the tie); ``[]`` for P1/P2.
    """
    if model.projection != "opencv":
        return []
    out, original, mask = [], model, model.global_active.copy()
    sl = block_slices(model.global_blocks)
    try:
        while True:
            S, alone, names = intrinsic_information(model, params)
            if not names:
                return out
            d = np.sqrt(np.diag(alone))
            w, V = np.linalg.eigh(S / np.outer(d, d))
            if w[0] >= rtol:
                return out
            v = np.abs(V[:, 0])
            name = min((n for n, c in zip(names, v) if c > 0.2 * v.max()), key=FIX_FIRST.index)
            if name in ("fx", "fy") and "fy" in names:
                out.append("fy")
                model, params = model.with_square_pixels(params)
                sl = block_slices(model.global_blocks)
            else:
                out.append(name)
                model.global_active[sl[name]] = False
    finally:
        original.global_active[:] = mask


def eccentricity_bias_px(model: TurntableModel, params: Params, target: DotGrid) -> np.ndarray:
    """``(N, 2)`` predicted ellipse centre minus projected dot centre of every observation, pixels,
    from the fitted pose of its frame (:func:`calib.detect.perspective_bias_px`; distortion, a
    second-order effect on the bias, is left out)."""
    R, t = model.cam_from_object(params)
    K = model.K(params)
    xy = target.points_in_obj()[:, :2]
    bias = np.zeros((model.n_observations, 2))
    for j in range(model.n_frames):
        sel = model.iframe == j
        if not sel.any():
            continue
        H = K @ np.column_stack([R[j, :, 0], R[j, :, 1], t[j]])
        bias[sel] = perspective_bias_px(H, xy[model.ipoint[sel]], target.dot_radius_mm)
    return np.nan_to_num(bias)


def with_observations(model: TurntableModel, uv) -> TurntableModel:
    """The same model (layout, masks, whitening) with other measured pixels ``uv (N, 2)``."""
    return TurntableModel(model.ipoint, model.iframe, uv, n_points=model.n_points,
                          n_frames=model.n_frames, motion=model.motion, projection=model.projection,
                          camera_model=model.camera_model, square_pixels=model.square_pixels,
                          sqrt_info=model.sqrt_info, point_active=model.point_active,
                          frame_active=model.frame_active, global_active=model.global_active)


def solve_pass(model: TurntableModel, params: Params, options: CalibrationOptions,
               final: bool) -> Result:
    """One engine solve; the history carries ``f_px``, ``tilt_deg``, ``distance`` and every option
    metric. The ``final`` solve adds the rejection rounds and the covariance; the eccentricity
    passes before it use every observation, so the correction converges without the set of
    observations changing under it."""
    metrics = {"f_px": model.f_px, "tilt_deg": model.tilt_deg, "distance": model.distance}
    metrics.update({name: (lambda p, fn=fn: fn(model, p)) for name, fn in options.metrics.items()})
    return solve(model, params, SolveOptions(
        solver=options.solver, max_iterations=options.max_iterations, loss=options.loss,
        loss_scale=options.loss_scale_px, reject_sigma=options.reject_sigma if final else None, compute_covariance=final,
        metrics=metrics))


# -- what the residuals and the halves say --------------------------------------------------------------

#: candidate terms a model may lack, tested on the residuals by :func:`missing_terms`: a name and
#: the general coefficients (reconstruct.geometry.cameras.FULL) it frees; of the radial terms only
#: the lowest order the model does not estimate is tested
MISSING_TERMS = (("fx != fy", ("fy",)), ("tangential distortion", ("p1", "p2")),
                 ("radial distortion", ("k1",)), ("radial distortion of higher order", ("k2",)),
                 ("radial distortion of higher order", ("k3",)))
#: a missing term is reported when a refit with it would be significant at this level (chi-square
#: of the cost decrease in units of sigma_hat^2) ...
MISSING_TERM_P = 1e-6
#: ... and explain at least this fraction of the residual sum of squares: on simulated and real
#: sequences fitted with the right model the candidates explain < 1 % (bench/calibration.py models)
MISSING_TERM_FRACTION = 0.05
#: the halves' differences are inconsistent with their predicted sigma below this chi-square tail
CROSS_VALIDATION_P = 1e-3


def _estimated_directions(model: TurntableModel) -> np.ndarray:
    """``(12, n)``: the combinations of OpenCV's coefficients (reconstruct.geometry.cameras.FULL) the model
    estimates (``f`` of P1/P2 is ``fx + fy``: square pixels)."""
    if model.projection == "opencv":
        sl = block_slices(model.global_blocks)
        all_names = model.camera_param_names
        S = cameras.selection(model.camera_model, model.square_pixels)
        return S[:, [i for i, n in enumerate(all_names) if model.global_active[sl[n]][0]]]
    sl, a = block_slices(model.global_blocks), model.global_active
    e = np.eye(len(cameras.FULL))
    cols = [e[0] + e[1]] if a[sl["f" if model.projection == "p1" else "s"]][0] else []
    cols += [e[2 + i] for i in range(2) if a[sl["pp"]][i]]
    cols += [e[4 + i] for i in range(2) if a[sl["k"]][i]]
    return np.array(cols).T.reshape(len(cameras.FULL), len(cols))


def missing_terms(model: TurntableModel, params: Params, result: Result) -> list:
    """Terms the camera model lacks that the residuals ask for (a score test on every observation,
    the rejected ones included: a pattern the 3-sigma pass would hide as outliers).

    Each candidate of :data:`MISSING_TERMS` that the model does not estimate is added, in the
    linearisation at the solution, to the model's own parameters (OpenCV's projection with every
    coefficient, :func:`reconstruct.geometry.cameras.project_opencv_jacobian`); the decrease of the sum of
    squares of a linear refit with it, over the residual sum of squares after a refit without it,
    is the fraction it explains; ``chi2`` is the decrease over ``sigma_hat^2``.

    Returns a list of dicts: ``term``, ``params`` (names), ``chi2``, ``dof``, ``explained``
    (fraction), ``fit`` (the coefficients' values in the refit), ``significant`` (chi2 beyond the
    :data:`MISSING_TERM_P` level and explained >= :data:`MISSING_TERM_FRACTION`).
    """
    general, pg = model.to_projection(params, "opencv", "FULL_OPENCV")
    n_full = len(cameras.FULL)
    general.global_active[-n_full:] = True
    J = dense_jacobian(general, pg)
    r = general.evaluate(pg, jacobians=False).residuals.ravel()
    B = _estimated_directions(model)
    base = np.hstack([J[:, :-n_full], J[:, -n_full:] @ B])
    Q = np.linalg.qr(base)[0]
    r_perp = r - Q @ (Q.T @ r)
    rss = float(r_perp @ r_perp)
    rank = np.linalg.matrix_rank(B) if B.size else 0
    out, radial_done = [], False
    for term, names in MISSING_TERMS:
        idx = [cameras.FULL.index(n) for n in names]
        C = np.eye(n_full)[:, idx]
        if np.linalg.matrix_rank(np.hstack([B, C])) < rank + len(idx):
            continue  # (part of) it is estimated already
        if term.startswith("radial"):
            if radial_done:
                continue
            radial_done = True
        Jc = J[:, -n_full:] @ C
        Jc_perp = Jc - Q @ (Q.T @ Jc)
        if np.linalg.norm(Jc_perp) <= 1e-9 * max(np.linalg.norm(Jc), 1e-300):
            continue  # the sequence cannot see it
        fit, *_ = np.linalg.lstsq(Jc_perp, r_perp, rcond=None)
        # r is W (u - uv): the refit moves the coefficients by -fit
        drop = float(np.sum((Jc_perp @ fit) ** 2))
        chi2 = drop / result.sigma_hat ** 2
        explained = drop / rss if rss > 0 else 0.0
        out.append({"term": term, "params": list(names), "chi2": chi2, "dof": len(idx),
                    "explained": explained,
                    "fit": (pg.globals_[-n_full:][idx] - fit).tolist(),
                    "significant": bool(chi2 > chi2_dist.isf(MISSING_TERM_P, len(idx))
                                        and explained >= MISSING_TERM_FRACTION)})
    return out


def intrinsics_with_sigma(result: "CalibrationResult") -> dict:
    """The estimated camera parameters of a usable result, ``{name: (value, sigma)}``: the camera
    model's parameters (COLMAP names) or, for P1/P2, ``f_px``, ``cx``, ``cy``, ``k1``, ``k2``;
    parameters held fixed are left out."""
    m, p, sig = result.model, result.params, result.sigma
    if m.projection == "opencv":
        names = cameras.CAMERA_MODELS[m.camera_model]
        held = set(result.unobservable) | set(result.options.fix)
        return {n: (v, s) for n, v, s in zip(names, m.camera_params(p), sig["params"])
                if s > 0 and n not in held}
    K, dist = m.K(p), m.dist_coeffs(p)
    values = {"f_px": (m.f_px(p), sig["f_px"]), "cx": (K[0, 2], sig["cx"]), "cy": (K[1, 2], sig["cy"]),
              "k1": (dist[0], sig["dist"][0]), "k2": (dist[1], sig["dist"][1])}
    return {n: v for n, v in values.items() if v[1] > 0}


def intrinsics_covariance(result: "CalibrationResult", names) -> np.ndarray:
    """``(k, k)`` covariance (at ``sigma_hat``) of the camera parameters ``names`` of
    :func:`intrinsics_with_sigma`, by the delta method from the engine's covariance."""
    m, g = result.model, result.params.globals_
    G = Gradient(result.engine.covariance, result.engine.sigma_hat)
    if m.projection == "opencv":
        block = lambda n: "fx" if (n == "fy" and m.square_pixels) else n
        terms = {n: {("global", block(n), 0, 0): 1.0} for n in names}
    else:
        sl = block_slices(m.global_blocks)
        if m.projection == "p1":
            focal = {("global", "f", 0, 0): 1.0}
        else:
            s_, eta = g[sl["s"]][0], g[sl["eta"]][0]
            focal = {("global", "s", 0, 0): 1.0 / eta, ("global", "eta", 0, 0): -s_ / eta ** 2}
        every = {"f_px": focal, "cx": {("global", "pp", 0, 0): 1.0}, "cy": {("global", "pp", 0, 1): 1.0},
                 "k1": {("global", "k", 0, 0): 1.0}, "k2": {("global", "k", 0, 1): 1.0}}
        terms = {n: every[n] for n in names}
    rows = np.zeros((len(names), len(G.rows)))
    for i, n in enumerate(names):
        for key, v in terms[n].items():
            rows[i, G.rows[key]] += v
    return rows @ result.engine.covariance.matrix @ rows.T * G.scale ** 2


def cross_validation(observations: GridObservations, options: CalibrationOptions,
                     result: "CalibrationResult") -> dict:
    """Calibrate the two halves of the used frames (alternate frames: both span the motion) apart,
    with the parameters the whole sequence held also held, and compare their camera parameters.

    For each parameter estimated in both, ``z = (a - b) / sqrt(sigma_a^2 + sigma_b^2)``. With an
    honest sigma ``z`` is a standard normal and ``|a - b| / 2`` estimates the whole sequence's
    sigma (each half has about twice its variance). Together: ``chi2 = d^T (C_a + C_b)^-1 d`` of
    the difference vector ``d`` with the halves' covariances (:func:`intrinsics_covariance`), a
    chi-square with one degree per parameter; ``ratio = sqrt(chi2 / k)`` (about 1 when the sigma
    is honest, the factor it is overconfident by otherwise); ``consistent``: ``chi2`` outside the
    :data:`CROSS_VALIDATION_P` tail.

    Returns a dict: ``halves`` (image indices), ``params`` {name: a, b, diff, sigma_diff, z,
    sigma (the whole sequence's), sigma_from_halves}, ``rms_z``, ``chi2``, ``ratio``, ``p_value``,
    ``worst`` (the name of the largest ``|z|``), ``consistent``; or ``{"halves", "status"}`` when a half cannot be calibrated.
    """
    frames = result.frames_used
    halves = [frames[0::2], frames[1::2]]
    opts = replace(options, cross_validate=False, min_frames=1,
                   fix=tuple(options.fix) + tuple(result.unobservable))
    fits = []
    for half in halves:
        keep = np.zeros(observations.n_images, bool)
        keep[half] = True
        uv = np.where(keep[:, None, None], observations.uv, np.nan)
        fits.append(calibrate(replace(observations, uv=uv), opts))
    out = {"halves": [h.tolist() for h in halves]}
    if not all(f.usable for f in fits):
        out["status"] = "; ".join(f"half {k}: {f.status} ({f.message})" for k, f in enumerate(fits)
                                  if not f.usable)
        return out
    a, b = (intrinsics_with_sigma(f) for f in fits)
    whole = intrinsics_with_sigma(result)
    table = {}
    for name in a:
        if name not in b or name not in whole:
            continue
        diff = a[name][0] - b[name][0]
        sd = float(np.hypot(a[name][1], b[name][1]))
        table[name] = {"a": a[name][0], "b": b[name][0], "diff": diff, "sigma_diff": sd,
                       "z": diff / sd, "sigma": whole[name][1], "sigma_from_halves": abs(diff) / 2}
    names = list(table)
    out.update(status="ok", params=table, rms_z=None, chi2=None, ratio=None, p_value=None, worst=None,
               consistent=True)
    if not names:
        return out
    z = np.array([table[n]["z"] for n in names])
    d = np.array([table[n]["diff"] for n in names])
    C = intrinsics_covariance(fits[0], names) + intrinsics_covariance(fits[1], names)
    chi2 = float(d @ np.linalg.lstsq(C, d, rcond=1e-12)[0])
    p = float(chi2_dist.sf(chi2, len(names)))
    out.update(rms_z=float(np.sqrt(np.mean(z ** 2))), chi2=chi2, ratio=float(np.sqrt(chi2 / len(names))),
               p_value=p, worst=max(names, key=lambda n: abs(table[n]["z"])),
               consistent=p >= CROSS_VALIDATION_P)
    return out


# -- the result -------------------------------------------------------------------------------------------

@dataclass
class CalibrationResult(Outcome):
    """A calibration and everything it was made from (a report needs no recomputation).

    Attributes
    ----------
    status : str
        ``"converged"`` / ``"max_iterations"`` (usable), ``"too_few_frames"``, or the engine's
        status of the last solve (``"failed"``, ``"degenerate"``, ...).
    message : str
    observations : GridObservations, the input.
    options : CalibrationOptions
    frames_used : (F,) int, image index of each model frame.
    model : TurntableModel or None, the last solve's model (its ``uv`` are the corrected centres).
    engine : reconstruct.engine.Result or None, the last solve (history, covariance, rejected).
    passes : list of Result, every solve (the first on the uncorrected centres).
    ipoint, iframe : (N,) int, point and model frame of each observation.
    uv_measured : (N, 2) the detected centres; ``uv_measured - bias_px`` went into the last solve.
    bias_px : (N, 2) eccentricity correction of the last solve (zero without correction).
    bias_passes : list of dict per solve: ``max_change_px`` of the correction, ``rms_bias_px``.
    initial : dict, the start values.
    sigma : dict, standard deviations (:func:`derived_sigmas`).
    off_homography : (n_images, rows*cols) bool or None, the labelled dots left out of the solve
        because they lie off their frame's robust homography (:func:`calib.grid.off_homography`).
    unobservable : list of str, camera-model parameters held at their start values because the
        sequence cannot determine them (:func:`unobservable`).
    model_error : list of dict, the terms missing from the model tested on the residuals
        (:func:`missing_terms`).
    cross_validation : dict or None, :func:`cross_validation`.
    warnings : list of str, model error and an overconfident sigma, in words.
    """

    status: str
    message: str
    observations: GridObservations
    options: CalibrationOptions
    frames_used: np.ndarray
    model: TurntableModel | None = None
    engine: Result | None = None
    passes: list = field(default_factory=list)
    ipoint: np.ndarray | None = None
    iframe: np.ndarray | None = None
    uv_measured: np.ndarray | None = None
    bias_px: np.ndarray | None = None
    bias_passes: list = field(default_factory=list)
    initial: dict = field(default_factory=dict)
    sigma: dict = field(default_factory=dict)
    off_homography: np.ndarray | None = None
    unobservable: list = field(default_factory=list)
    model_error: list = field(default_factory=list)
    cross_validation: dict | None = None
    warnings: list = field(default_factory=list)

    @property
    def usable(self) -> bool:
        return self.engine is not None and self.engine.usable and self.status in USABLE

    @property
    def params(self) -> Params | None:
        return None if self.engine is None else self.engine.params

    def residuals_px(self) -> np.ndarray:
        """``(N, 2)`` predicted minus corrected measured centres, pixels."""
        return self.model.project(self.params) - self.model.uv

    def used(self) -> np.ndarray:
        """``(N,)`` bool, observations not rejected."""
        return ~self.engine.rejected

    def per_frame_rms_px(self) -> np.ndarray:
        """RMS residual (pixels, over the used observations) per image; NaN where not used."""
        e2 = np.sum(self.residuals_px() ** 2, axis=1)
        out = np.full(self.observations.n_images, np.nan)
        for j, image in enumerate(self.frames_used):
            sel = (self.iframe == j) & self.used()
            if sel.any():
                out[image] = np.sqrt(np.mean(e2[sel]))
        return out

    def camera(self):
        """``(name, params)``: the COLMAP camera model and its parameters in COLMAP's order; for
        P1/P2 the smallest one holding the estimate (``SIMPLE_PINHOLE`` without distortion,
        ``SIMPLE_RADIAL`` with ``k1``, ``RADIAL`` with ``k1, k2``)."""
        m, p = self.model, self.params
        if m.projection == "opencv":
            return m.camera_model, m.camera_params(p)
        sl = block_slices(m.global_blocks)
        k_active = m.global_active[sl["k"]]
        name = "RADIAL" if k_active[1] else "SIMPLE_RADIAL" if k_active[0] else "SIMPLE_PINHOLE"
        full = m.full_intrinsics(p)
        if name != "RADIAL":
            full[4:] = 0.0  # the inactive k are zero
        return name, cameras.params_from_full(name, full)

    def report_observations(self) -> dict:
        """The ``observations`` mapping of :func:`reconstruct.output.report.write_calibration_report`,
        frames numbered by image."""
        return {"frame": self.frames_used[self.iframe], "point": self.ipoint,
                "uv_observed": self.model.uv, "uv_predicted": self.model.project(self.params),
                "rejected": self.engine.rejected}

    def to_json(self) -> dict:
        """The ``calib.json`` content (docs/calibrate-camera.md), JSON-ready (NaN -> None)."""
        obs = self.observations
        W, H = obs.image_size
        out = {"status": self.status, "message": self.message, "usable": self.usable,
               "projection": "opencv" if self.options.camera_model else self.options.projection,
               "motion": self.options.motion,
               "image_size": [W, H], "target": obs.target.kind, "grid": {"rows": obs.target.rows, "cols": obs.target.cols,
                                               "pitch_mm": obs.target.pitch_mm,
                                               "dot_diameter_mm": obs.target.dot_diameter_mm},
               "frames_used": int(len(self.frames_used)),
               "frame_status": list(obs.status), "image_paths": obs.image_paths}
        if self.off_homography is not None:
            out["off_homography"] = [int(n) for n in self.off_homography.sum(axis=1)]
        if self.engine is None:
            return _jsonable(out)
        m, p = self.model, self.params
        g, sl = p.globals_, block_slices(m.global_blocks)
        K = m.K(p)
        R_co, t_co = m.cam_from_object(p)
        if m.motion == "turntable":
            R_ct, t_ct, c = m.R_cam_table(p), m.t_cam_table(p), g[sl["c"]]
        else:
            R_ct, t_ct, c = R_co[0], t_co[0], np.zeros(3)
        angles = [None] * obs.n_images
        rvecs, tvecs = [None] * obs.n_images, [None] * obs.n_images
        for j, image in enumerate(self.frames_used):
            if m.motion == "turntable":
                angles[image] = float(np.degrees(p.frames[j, 0]))
            rvecs[image] = Rotation.from_matrix(R_co[j]).as_rotvec().tolist()
            tvecs[image] = t_co[j].tolist()
        residual = np.linalg.norm(self.residuals_px(), axis=1)
        used = self.used()
        f = m.f_px(p)
        name, values = self.camera()
        dist = m.dist_coeffs(p).tolist()
        out.update({
            "model": name, "params": values.tolist(),
            "K": K.tolist(), "f_px": f, "fx": float(K[0, 0]), "fy": float(K[1, 1]),
            "s": f / t_ct[2], "eta": 1.0 / t_ct[2],
            "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "dist": dist + [0.0] * (5 - len(dist)),
            "unobservable": list(self.unobservable), "cross_validation": self.cross_validation,
            "model_error": self.model_error, "warnings": list(self.warnings),
            "R_cam_table": R_ct.tolist(), "q_cam_table": quat_from_matrix(R_ct).tolist(),
            "t": t_ct.tolist(), "c": np.asarray(c).tolist(),
            "tilt_deg": float(tilt_deg_of_quat(quat_from_matrix(R_ct))),
            "distance": float(np.linalg.norm(t_ct)), "angles_deg": angles,
            "rvecs": rvecs, "tvecs": tvecs,
            "rms_px": float(np.sqrt(np.mean(residual[used] ** 2))),
            "worst_residual_px": float(residual[used].max()),
            "sigma_hat_px": self.engine.sigma_hat,
            "rejected": int((~used).sum()), "observations": int(len(used)),
            "per_frame_rms_px": self.per_frame_rms_px().tolist(),
            "sigma": self.sigma, "iterations": int(sum(r.iterations for r in self.passes)),
            "history": _combined_history(self.passes),
            "bias_passes": self.bias_passes,
            "initial": {k: v for k, v in self.initial.items() if k not in ("q_j", "t_j")},
        })
        if self.sigma.get("angles_deg") is not None:
            sig = [None] * obs.n_images
            for j, image in enumerate(self.frames_used):
                sig[image] = self.sigma["angles_deg"][j]
            out["sigma"] = dict(self.sigma, angles_deg=sig)
        return _jsonable(out)


def _combined_history(passes) -> list:
    """Histories of every solve, one list: ``iteration`` counts over all of them and ``pass``
    numbers the solve (0 = before the eccentricity correction)."""
    out, offset = [], 0
    for k, r in enumerate(passes):
        for entry in r.history:
            out.append(dict(entry, iteration=entry["iteration"] + offset, **{"pass": k}))
        offset = out[-1]["iteration"] if out else offset
    return out


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    return x


# -- the entry point --------------------------------------------------------------------------------------

def calibrate(observations: GridObservations, options: CalibrationOptions | None = None) -> CalibrationResult:
    """Calibrate a camera from labelled grid observations (see the module notes).

    Parameters
    ----------
    observations : GridObservations (from :func:`observe_images`, or exact simulated centres).
    options : CalibrationOptions, defaults if None.

    Returns
    -------
    CalibrationResult
        ``status`` says why when the result is not usable (``"too_few_frames"``, an engine status).
        Bad options raise ``ValueError``.
    """
    options = CalibrationOptions() if options is None else options
    options.check()
    off = np.array([off_homography(uv, observations.target) if options.screen_labels
                    else np.zeros(observations.target.n_dots, bool) for uv in observations.uv])
    # the solve sees only the dots on their frame's robust homography (init and LM alike)
    obs = replace(observations, uv=np.where(off[:, :, None], np.nan, observations.uv))
    frames = obs.frames_found()
    base = dict(observations=observations, options=options, frames_used=frames,
                off_homography=off)
    if len(frames) < options.min_frames:
        rejected = sum(str(st).startswith(REJECTED) for st in obs.status)
        why = (f" ({rejected} more rejected as no turntable turn of the frame before them: is an "
               "early image from another sequence or the grid moved on the table?)") if rejected else ""
        return CalibrationResult(TOO_FEW_FRAMES, f"the grid was found in {len(frames)} of "
                                 f"{obs.n_images} images{why}, need at least {options.min_frames}",
                                 **base)
    sel = np.isfinite(obs.uv[frames, :, 0])
    iframe, ipoint = np.nonzero(sel)
    uv_measured = obs.uv[frames][sel]
    values = initial_values(obs, frames, options)
    model, params = build_model(ipoint, iframe, uv_measured, obs.target.points_in_obj(), len(frames),
                                options, values)
    held = unobservable(model, params)
    if held:
        model, params = build_model(ipoint, iframe, uv_measured, obs.target.points_in_obj(),
                                    len(frames), options, values, fixed=held)
    if 2 * len(ipoint) <= int(model.global_active.sum() + model.frame_active.sum()):
        return CalibrationResult("degenerate", f"{len(ipoint)} dots give {2 * len(ipoint)} residuals "
                                 f"for {int(model.global_active.sum() + model.frame_active.sum())} "
                                 "parameters", **base, ipoint=ipoint, iframe=iframe,
                                 uv_measured=uv_measured, initial=values)
    bias = np.zeros_like(uv_measured)
    passes, bias_passes = [], []
    correct_bias = options.correct_bias and obs.target.dot_radius_mm is not None  # corners: none
    n_passes = options.max_bias_passes if correct_bias else 1
    for k in range(n_passes):
        model = with_observations(model, uv_measured - bias)
        result = solve_pass(model, params, options, final=False)
        passes.append(result)
        if not result.usable:
            break
        params = result.params
        if not correct_bias:
            break
        new_bias = eccentricity_bias_px(model, params, obs.target)
        change = float(np.max(np.abs(new_bias - bias)))
        bias_passes.append({"pass": k, "rms_bias_px": float(np.sqrt(np.mean(np.sum(bias ** 2, 1)))),
                            "max_bias_px": float(np.max(np.linalg.norm(bias, axis=1))),
                            "max_change_px": change, "rms_px": result.history[-1]["rms_px"],
                            "f_px": model.f_px(params), "tilt_deg": model.tilt_deg(params),
                            "distance": model.distance(params)})
        bias = new_bias
        if change < options.bias_tolerance_px:
            break
    last = passes[-1]
    if last.usable:
        # the final solve at the final centres: the rejection rounds and the covariance
        model = with_observations(model, uv_measured - bias)
        last = solve_pass(model, params, options, final=True)
        passes.append(last)
    out = CalibrationResult(last.status, last.message, **base, model=model, engine=last,
                            passes=passes, ipoint=ipoint, iframe=iframe, uv_measured=uv_measured,
                            bias_px=bias, bias_passes=bias_passes, initial=values, unobservable=held)
    if last.usable and not model.f_px(last.params) > 0:
        # the image of a plane is also fitted by the camera turned half round its axis with f < 0
        # (P1), or with the grid behind it (P2, eta < 0): a mirror solution, not a calibration
        out.status = MIRRORED
        out.message = (f"the solve ended at f = {model.f_px(last.params):.4g} px, the mirror image "
                       "of a camera (gross outliers can pull it there)")
    elif last.usable:
        out.sigma = derived_sigmas(model, last.params, last)
        out.model_error = missing_terms(model, last.params, last)
        out.warnings += [f"the residuals have a pattern the model lacks: {e['term']} (a refit with "
                         f"{', '.join(e['params'])} explains {100 * e['explained']:.0f} % of the "
                         f"residual variance over all {model.n_observations} points, rejected ones "
                         "included): model error, not outliers" for e in out.model_error
                         if e["significant"]]
        if options.cross_validate and len(frames) >= 2 * max(2, options.min_frames):
            out.cross_validation = cross_validation(observations, options, out)
            cv = out.cross_validation
            if cv.get("consistent") is False:
                out.warnings.append(
                    f"the halves of the frames differ by {cv['ratio']:.2g}x their predicted standard "
                    f"deviation (chi-square {cv['chi2']:.3g} for {len(cv['params'])} parameters, p "
                    f"{cv['p_value']:.2g}; worst {cv['worst']}): the reported sigma is overconfident "
                    f"by about that factor")
    return out
