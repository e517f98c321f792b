"""Structure and motion from turntable tracks (Szeliski & Kang 1993, sections 8 and 10).

>>> result = reconstruct(tracks, camera, SfmOptions(mode="turntable"))   # doctest: +SKIP

* **Initialisation** (section 8): every point starts on the constant-depth plane through the object
  origin, back-projected from the frame nearest the middle of the first window; turntable angles
  start at 0, free-motion rotations at the identity and translations at zero. No algebraic
  initialisation. With the camera known and steps above ``PAIRS_MIN_STEP_DEG`` the angles start
  instead from the steps between pairs of frames (:func:`pair_step_angles`), where the flat start
  falls into wrong minima.
* **Modes**: ``turntable`` estimates one angle per frame and the points with the camera known
  (``refine_camera`` also estimates ``q_cam_table``, ``t`` and ``f`` or ``s, eta``, with the
  principal point known); ``free`` estimates a quaternion and a translation per frame (section 8.2),
  ``refine_camera`` then also estimates the focal length (P1).
* **Incremental scheme** (section 8.1): with more frames than ``SfmOptions.batch_max_frames``, over
  more than ``INCREMENTAL_MIN_TOTAL_DEG`` when the pair steps tell, the solve starts on the first ``initial_frames`` frames and grows the window by ``growth`` (a fraction
  of its size) per stage; the motion of new frames is extrapolated linearly from the solved ones, and
  points join once they have two observations in the window.
* **Depth reversal** (section 10): after the first stage and at the end, the structure is reflected
  about the constant-depth plane through the object origin in frame 0's camera, the motion mirrored
  to match, and the reflection re-solved; the branch in front of the camera, else the lower cost,
  is kept (:func:`reflection_verdict`). A first window that cannot tell them apart is solved again
  as part of the next.
* **Usable or not** (:func:`usability`): a converged solve is still refused (``behind_camera``,
  ``ambiguous``, ``uncertain``) when the data do not determine it.
* **Robustness**: partial tracks; whole tracks whose RMS residual exceeds 3 robust sigma are
  dropped after each stage (:func:`bad_tracks`); the engine's per-observation 3-sigma rejection in
  the last stage; optionally the engine's Huber or Cauchy loss (``SfmOptions.loss``); the
  per-iteration history with the 3D error against the truth when given.
* **Uncertainty**: the covariance of the final solve at the noise the residuals show gives the
  points' median standard deviation (``point_sigma``, the ``uncertain`` status) and a standard
  deviation of every reported angle and global (``sigma``, :func:`scan_sigmas`; None for one the
  gauge sets, :func:`gauge_reasons`).
* **Camera estimated** (``refine_camera``): a negative focal length is mapped to its exact
  mirror twin (:func:`camera_in_front`) and the solution is turned about the axis to the
  ``R_cam_table = Rx(tilt)`` convention (:func:`turn_to_convention`).

Frames are the distinct ``frame`` ids of the tracks (a frame id without observations has no angle);
points are the tracks with at least two observations. Gauge freedoms are fixed with
:func:`reconstruct.geometry.model.recommended_masks`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from reconstruct.geometry import cameras
from reconstruct.geometry.align import align_affine, align_projective, align_similarity
from reconstruct.engine import Result, SolveOptions, solve
from reconstruct.engine.api import rejection_sigma, robust_sigma
from reconstruct.engine.layout import Layout
from reconstruct.engine.loss import LOSSES, correction
from reconstruct.geometry.model import TurntableModel, look_at, recommended_masks, sqrt_info_point
from reconstruct.geometry.problem import Params
from reconstruct.geometry.rotations import quat_from_matrix, quat_from_rotvec, quat_to_matrix, rz, skew
from reconstruct.features.tracks import Tracks
from reconstruct.geometry.uncertainty import Gradient, angle_about_axis_gradient_deg, derived_sigmas

MODES = ("turntable", "free")
#: Huber and Cauchy scales (standard deviations) of 95 % asymptotic efficiency under Gaussian noise
ROBUST_SCALES = {"none": 1.0, "huber": 1.345, "cauchy": 2.3849}
ANGLE_STARTS = ("auto", "flat", "pairs")
OK = "ok"
NO_PARALLAX = "no_parallax"
#: a scan whose tracks all move less than this many pixels has no usable parallax: every structure
#: explains it (half a pixel is well below any tracker's displacement between 1-degree frames).
MIN_PARALLAX_PX = 0.5


def _field(calib: dict, key: str, shape) -> np.ndarray:
    """``calib[key]`` as a finite float array of ``shape`` (any shape when None), else ValueError."""
    try:
        v = np.asarray(calib[key], dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"calib.json {key} must be numbers, got {calib[key]!r}") from None
    if (shape is not None and v.shape != shape) or not np.all(np.isfinite(v)):
        want = "finite numbers" if shape is None else f"finite numbers of shape {shape}"
        raise ValueError(f"calib.json {key} must be {want}, got {calib[key]!r}")
    return v


# -- the camera ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Camera:
    """A turntable rig: pinhole intrinsics and the table-to-camera pose.

    Attributes
    ----------
    f_px : float, focal length in pixels, > 0.
    pp : (2,) principal point ``(cx, cy)`` in pixels.
    q_cam_table : (4,) unit quaternion ``(w, x, y, z)`` of ``R_cam_table``.
    t_cam_table : (3,) the table origin in the camera frame, ``t_z > 0``.
    k : (2,) radial distortion ``k1, k2`` (OpenCV, normalized coordinates).
    image_size : (W, H) pixels, or None.
    source : str, where the camera came from (``"calib.json"``, ``"guess"``, ``"truth"``,
        ``"opencv-yaml"``).
    intrinsics : (12,) or None, OpenCV's coefficients ``fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5,
        k6`` (:data:`reconstruct.geometry.cameras.FULL`) of a camera that P1/P2 cannot hold
        (``fx != fy``, tangential or higher distortion): then the scan uses OpenCV's projection with
        ``camera_model`` and ``f_px, pp, k`` repeat ``fx, (cx, cy), (k1, k2)``. None: P1/P2.
    camera_model : str or None, the COLMAP model of ``intrinsics``.
    """

    f_px: float
    pp: tuple
    q_cam_table: tuple
    t_cam_table: tuple
    k: tuple = (0.0, 0.0)
    image_size: tuple | None = None
    source: str = "given"
    intrinsics: tuple | None = None
    camera_model: str | None = None

    def __post_init__(self):
        for name, size in (("pp", 2), ("q_cam_table", 4), ("t_cam_table", 3), ("k", 2)):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (size,) or not np.all(np.isfinite(v)):
                raise ValueError(f"camera {name} must be {size} finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if not (np.isfinite(self.f_px) and self.f_px > 0):
            raise ValueError(f"camera f_px must be a finite number > 0, got {self.f_px!r}")
        if abs(np.linalg.norm(self.q_cam_table) - 1.0) > 1e-6:
            raise ValueError(f"camera q_cam_table must have unit norm, got {self.q_cam_table!r}")
        if not self.t_cam_table[2] > 0:
            raise ValueError(f"camera t_cam_table must put the table in front (t_z > 0), got "
                             f"{self.t_cam_table!r}")
        if self.image_size is not None:
            w, h = self.image_size
            if int(w) != w or int(h) != h or w < 1 or h < 1:
                raise ValueError(f"camera image_size must be two positive integers, got {self.image_size!r}")
            object.__setattr__(self, "image_size", (int(w), int(h)))
        if self.intrinsics is not None:
            full = np.asarray(self.intrinsics, dtype=float)
            if full.shape != (len(cameras.FULL),) or not np.all(np.isfinite(full)) or not np.all(full[:2] > 0):
                raise ValueError(f"camera intrinsics must be OpenCV's {len(cameras.FULL)} coefficients "
                                 f"{cameras.FULL} with fx, fy > 0, got {self.intrinsics!r}")
            model = cameras.check_model(self.camera_model or cameras.smallest_model(full))
            cameras.params_from_full(model, full)  # ValueError when the model cannot hold it
            object.__setattr__(self, "intrinsics", tuple(float(x) for x in full))
            object.__setattr__(self, "camera_model", model)

    def K(self) -> np.ndarray:
        """``(3, 3)`` pinhole matrix (``fx, fy`` of ``intrinsics``, else ``f_px``)."""
        if self.intrinsics is not None:
            return cameras.K_matrix(self.intrinsics)
        return np.array([[self.f_px, 0, self.pp[0]], [0, self.f_px, self.pp[1]], [0, 0, 1.0]])

    def dist(self) -> np.ndarray:
        """OpenCV's distortion vector (``(k1, k2, 0, 0)`` for P1/P2)."""
        if self.intrinsics is not None:
            return cameras.opencv_dist(self.intrinsics)
        return np.array([self.k[0], self.k[1], 0.0, 0.0])

    @classmethod
    def from_intrinsics(cls, K, dist, pose: "Camera", source: str, camera_model: str | None = None,
                        image_size=None) -> "Camera":
        """The camera of an OpenCV ``K`` (no skew) and ``distCoeffs`` (0, 4, 5 or 8) with the table
        pose of ``pose``: P1/P2 when they hold it (square pixels, ``k1, k2`` only), else OpenCV's
        projection with ``camera_model`` (default the smallest model that holds it)."""
        full = cameras.full_from_opencv(K, dist)
        square = abs(full[0] - full[1]) <= 1e-9 * full[0] and not np.any(full[6:])
        general = None if square and camera_model in (None, "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL") \
            else tuple(full)
        return cls(float(full[0]), (full[2], full[3]), pose.q_cam_table, pose.t_cam_table,
                   (full[4], full[5]), image_size, source, general,
                   None if general is None else camera_model)

    @classmethod
    def from_opencv_yaml(cls, path) -> "Camera":
        """The intrinsics of an OpenCV FileStorage file (``camera_matrix``, ``distortion_coefficients``,
        optional ``image_width``, ``image_height``), as ``cv2.FileStorage`` and calibrate-camera's
        ``--opencv-yaml`` write them; the table pose is not in it: :meth:`guess`'s, to be refined
        (``SfmOptions.refine_camera`` with ``refine_intrinsics=False``). ValueError naming what is
        missing or wrong."""
        import cv2
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        try:
            if not fs.isOpened():
                raise ValueError(f"{path} is not an OpenCV FileStorage file (YAML or XML)")
            K = fs.getNode("camera_matrix").mat()
            dist = fs.getNode("distortion_coefficients").mat()
            w, h = fs.getNode("image_width").real(), fs.getNode("image_height").real()
        finally:
            fs.release()
        if K is None:
            raise ValueError(f"{path} has no camera_matrix (a 3x3 matrix)")
        size = (int(w), int(h)) if w > 0 and h > 0 else None
        if size is None:
            raise ValueError(f"{path} has no image_width and image_height: the pose guess needs them")
        return cls.from_intrinsics(K, np.zeros(0) if dist is None else dist, cls.guess(size),
                                   "opencv-yaml", image_size=size)

    @classmethod
    def from_calib_json(cls, calib: dict) -> "Camera":
        """The camera of a ``calib.json`` dict (docs/calibrate-camera.md: ``K``, ``dist``,
        ``q_cam_table``, ``t``, ``image_size``, and ``model`` when present). ``fx != fy``,
        tangential or higher distortion are kept as they are (OpenCV's projection,
        :meth:`from_intrinsics`); skew is refused. Any field of the wrong type or shape raises
        ``ValueError`` naming it."""
        if not isinstance(calib, dict):
            raise ValueError(f"calib.json must hold a JSON object, got {type(calib).__name__}")
        missing = [k for k in ("K", "q_cam_table", "t") if k not in calib or calib[k] is None]
        if missing:
            raise ValueError(f"calib.json lacks {missing} (is it a usable calibration?)")
        K = _field(calib, "K", (3, 3))
        dist = np.zeros(0) if calib.get("dist") is None else _field(calib, "dist", None).ravel()
        if 0 < dist.size < 4:
            dist = np.r_[dist, np.zeros(4 - dist.size)]  # k1 (k2) alone: the rest zero
        model = calib.get("model")
        if model is not None and (not isinstance(model, str) or model.upper() not in cameras.CAMERA_MODELS):
            raise ValueError(f"calib.json model must be one of {', '.join(cameras.CAMERA_MODELS)}, got {model!r}")
        size = calib.get("image_size")
        if size is not None:
            v = _field(calib, "image_size", (2,))
            if np.any(v != np.round(v)) or np.any(v < 1):
                raise ValueError(f"calib.json image_size must be two positive integers, got {size!r}")
            size = (int(v[0]), int(v[1]))
        try:
            full = cameras.full_from_opencv(K, dist)
        except ValueError as e:
            raise ValueError(f"calib.json: {e}") from None
        pose = cls(float(full[0]), (full[2], full[3]), tuple(_field(calib, "q_cam_table", (4,))),
                   tuple(_field(calib, "t", (3,))))
        return cls.from_intrinsics(K, dist, pose, "calib.json", model and model.upper(), size)

    @classmethod
    def guess(cls, image_size, tilt_deg: float = 135.0, fov_deg: float = 30.0,
              distance: float = 1000.0) -> "Camera":
        """The documented default when no calibration is given: principal point at the image centre,
        focal length giving ``fov_deg`` across the larger image side, camera ``tilt_deg`` (135 = 45°
        above the table) looking at the table origin from ``distance`` (which only sets the unit of
        the reconstruction). Meant to be refined (``SfmOptions.refine_camera``)."""
        w, h = image_size
        f = 0.5 * max(w, h) / np.tan(np.radians(fov_deg) / 2)
        elevation = np.radians(tilt_deg - 90.0)
        eye = distance * np.array([0.0, -np.cos(elevation), np.sin(elevation)])
        R_cam_table, t_cam_table = look_at(eye)
        return cls(f, ((w - 1) / 2, (h - 1) / 2), tuple(quat_from_matrix(R_cam_table)),
                   tuple(t_cam_table), image_size=(w, h), source="guess")

    def to_json(self) -> dict:
        out = {"f_px": self.f_px, "pp": list(self.pp), "q_cam_table": list(self.q_cam_table),
               "t_cam_table": list(self.t_cam_table), "k": list(self.k),
               "image_size": None if self.image_size is None else list(self.image_size),
               "source": self.source}
        if self.intrinsics is not None:
            out.update(model=self.camera_model,
                       params=cameras.params_from_full(self.camera_model, self.intrinsics).tolist(),
                       K=self.K().tolist(), dist=self.dist().tolist())
        return out


# -- options and result ---------------------------------------------------------------------------------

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


@dataclass
class SfmResult:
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
        """Per model frame, degrees: the turntable angle, or for free motion the signed rotation
        angle of ``R_j`` about the mean rotation axis, unwrapped over the frames."""
        if self.model.motion == "turntable":
            return np.degrees(self.params.frames[:, 0])
        rotvec = _rotvecs(self.model.value(self.params, "q_j"))
        return np.degrees(np.unwrap(rotvec @ mean_axis(rotvec)))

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
        """``values (n_frames,)`` per model frame as a list over the frame ids ``0..max``, None for
        an id without a model frame."""
        out = [None] * (int(self.tracks.frame.max()) + 1)
        for fid, v in zip(self.frame_ids, values):
            out[int(fid)] = _plain(v)
        return out

    def to_json(self) -> dict:
        """The ``scan.json`` content (docs/turntable-scan.md), JSON-ready."""
        out = {"status": self.status, "message": self.message, "usable": self.usable,
               "mode": self.options.mode, "refine_camera": self.options.refine_camera,
               "camera_source": self.camera.source, "iterations": int(self.iterations),
               "history": [{k: _plain(v) for k, v in h.items()} for h in self.history],
               "stages": [{k: ({a: _plain(b) for a, b in v.items()} if isinstance(v, dict) else _plain(v))
                           for k, v in st.items()} for st in self.stages],
               "depth_reversals": int(self.depth_reversals),
               "angle_start": self.angle_start}
        if self.model is None:
            return out
        m, p = self.model, self.params
        angles = self.per_frame_id(self.angles_deg())
        K = m.K(p)
        out.update({
            "angles_deg": angles,
            "f_px": m.f_px(p), "K": K.tolist(), "pp": K[:2, 2].tolist(),
            "k": m.dist_coeffs(p)[:2].tolist(), "q_cam_table": m.value(p, "q_cam_table").tolist(),
            "t_cam_table": m.t_cam_table(p).tolist(), "c": m.value(p, "c").tolist(),
            "tilt_deg": m.tilt_deg(p), "distance": m.distance(p),
            "image_size": None if self.camera.image_size is None else list(self.camera.image_size),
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


def truth_rows(track_ids: np.ndarray, truth_points: np.ndarray):
    """``(known (n,) bool, points (n, 3))``: the true point of each track id, where there is one
    (id inside ``truth_points`` and a finite row; NaN rows mark tracks without a true point)."""
    inside = track_ids < len(truth_points)
    Y = np.full((track_ids.size, 3), np.nan)
    Y[inside] = truth_points[track_ids[inside]]
    return np.all(np.isfinite(Y), axis=1), Y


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


# -- problem pieces -----------------------------------------------------------------------------------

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


def _focal_blocks(model: TurntableModel) -> tuple:
    """The focal-length blocks of a P1 or OpenCV-projection model (``f``, or ``fx`` and ``fy``)."""
    return tuple(b.name for b in model.global_blocks if b.name in ("f", "fx", "fy"))


def camera_globals(model: TurntableModel, camera: Camera) -> Params:
    """Neutral parameters of ``model`` carrying ``camera`` in its globals (P1, P2 or OpenCV's)."""
    t = np.asarray(camera.t_cam_table)
    if model.projection == "opencv":
        values = dict(zip(cameras.CAMERA_MODELS[model.camera_model],
                          cameras.params_from_full(model.camera_model, camera.intrinsics)))
        return model.initial_params(q_cam_table=np.asarray(camera.q_cam_table), t=t, **values)
    values = dict(q_cam_table=np.asarray(camera.q_cam_table), pp=np.asarray(camera.pp),
                  k=np.asarray(camera.k))
    if model.projection == "p1":
        values.update(t=t, f=camera.f_px)
    else:
        values.update(t_xy=t[:2], s=camera.f_px / t[2], eta=1.0 / t[2])
    return model.initial_params(**values)


def plane_points(uv: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Back-project pixels onto the constant-depth plane through the object origin (section 8).

    Parameters
    ----------
    uv : (n, 2) pixels, one per point.
    R, t : (n, 3, 3), (n, 3), the pose ``p_in_cam = R p_in_obj + t`` of each pixel's frame.
    K : (3, 3) pinhole matrix (distortion ignored: this is only a start).

    Returns
    -------
    (n, 3) object-frame points at camera depth ``t_z`` (the depth of the object origin).
    """
    depth = t[:, 2]
    x_cam = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * depth,
                      (uv[:, 1] - K[1, 2]) / K[1, 1] * depth, depth], axis=1)
    return np.einsum("nba,nb->na", R, x_cam - t)


def scale_component(model: TurntableModel, params: Params) -> int:
    """The coordinate of point 0 that fixes the scale gauge of free-motion SfM.

    With frame 0's pose fixed, the remaining gauge scales the scene about frame 0's camera centre
    ``C_0``: point 0 moves along ``p_0 - C_0``, so fixing its largest component removes the scale.
    This is used instead of :func:`recommended_masks`' choice of a ``t_j`` component, because at
    the flat start (every frame at the identity) that choice has no scale direction to go by, and a
    ``t_j`` component held at 0 can pull the solution to scale 0 (seen on the sphere test at 1°).
    """
    R, t = model.cam_from_object(params)
    centre = -R[0].T @ t[0]
    return int(np.argmax(np.abs(params.points[0] - centre)))


#: the pairs start (:func:`pair_step_angles`) replaces the flat start's zero angles (``angle_start
#: "auto"``) when the median estimated step exceeds this: well inside the 15 degrees per frame up to
#: which the flat start was measured to converge (docs/reliability.md), and far above the error of a
#: step estimated from a short baseline
PAIRS_MIN_STEP_DEG = 5.0
#: the incremental scheme is for a wide range of views (the paper's section 8.1: more than 60 deg);
#: over less, the first windows hold a few degrees and may settle on a wrong depth that later stages
#: keep (measured: free motion, 21 frames over 28 deg, 3D error 38 incremental, 5.2 in one batch)
INCREMENTAL_MIN_TOTAL_DEG = 60.0
#: frame pairs sharing fewer tracks give no step estimate (the epipolar search fits one angle; eight
#: correspondences keep a few wrong ones from deciding it)
PAIRS_MIN_COMMON = 8
#: the step of a pair is searched with at most this many of its shared tracks, evenly spread (one
#: angle from hundreds of correspondences is plenty; the grid search costs 720 per track)
PAIRS_MAX_POINTS = 200
#: the epipolar error of one correspondence counts at most this many pixels (a truncated quadratic:
#: gross track errors do not decide the angle)
PAIRS_CAP_PX = 3.0


def epipolar_cost(x_a: np.ndarray, x_b: np.ndarray, R_cam_table: np.ndarray, t_cam_table: np.ndarray,
                  steps_rad: np.ndarray, f_px: float) -> np.ndarray:
    """Truncated Sampson cost of turning the table by each of ``steps_rad`` between two frames.

    With the camera fixed, a point seen in frame ``a`` at ``x_a = R_ct Rz(theta_a) p + t_ct`` is
    seen in frame ``b`` at ``R_rel (x_a - t_ct) + t_ct``, ``R_rel = R_ct Rz(theta_b - theta_a)
    R_ct^T``: the essential matrix is ``[t_ct - R_rel t_ct]_x R_rel``.

    Parameters
    ----------
    x_a, x_b : (n, 2) normalized image coordinates of the same n points in frames a and b.
    R_cam_table, t_cam_table : (3, 3), (3,) the rig.
    steps_rad : (G,) candidate ``theta_b - theta_a``, radians, none exactly 0.
    f_px : focal length (the Sampson distance is returned in pixels).

    Returns
    -------
    (G,) sum over the points of ``min(d^2, PAIRS_CAP_PX^2)``, ``d`` the Sampson distance in pixels.
    """
    x_a, x_b = np.asarray(x_a, float), np.asarray(x_b, float)
    if x_a.ndim != 2 or x_a.shape[1] != 2 or x_b.shape != x_a.shape:
        raise ValueError(f"x_a and x_b must be two (n, 2) arrays, got {x_a.shape} and {x_b.shape}")
    R_rel = np.einsum("ab,gbc,dc->gad", R_cam_table, rz(np.asarray(steps_rad, float)), R_cam_table)
    t_rel = t_cam_table - R_rel @ t_cam_table
    E = skew(t_rel) @ R_rel
    ha, hb = np.c_[x_a, np.ones(len(x_a))], np.c_[x_b, np.ones(len(x_b))]
    Ea = np.einsum("gij,nj->gni", E, ha)
    Eb = np.einsum("gji,nj->gni", E, hb)
    num = np.einsum("ni,gni->gn", hb, Ea) ** 2
    den = Ea[..., 0] ** 2 + Ea[..., 1] ** 2 + Eb[..., 0] ** 2 + Eb[..., 1] ** 2
    d2 = f_px ** 2 * num / np.maximum(den, 1e-300)
    return np.minimum(d2, PAIRS_CAP_PX ** 2).sum(axis=1)


def pair_step_angles(data: _Data, camera: Camera) -> np.ndarray | None:
    """``(F,)`` turntable angles (radians, frame 0 at 0) chained from frame-pair steps, or None
    when fewer than half of the frames have a pair to go by.

    Each frame is paired with the one of its two predecessors that shares more tracks (at least
    ``PAIRS_MIN_COMMON``; a tie: the nearer); the step is the minimum of :func:`epipolar_cost` of
    at most ``PAIRS_MAX_POINTS`` of the shared tracks over a 0.5 degree grid on (-180, 180],
    refined to 0.01 degree. A frame without a pair repeats the previous step.
    The camera (intrinsics, distortion, ``R_cam_table``, ``t_cam_table``) is taken as known.
    """
    import cv2
    x = cv2.undistortPoints(data.uv.reshape(-1, 1, 2), camera.K(), camera.dist()).reshape(-1, 2)
    R_ct, t_ct = quat_to_matrix(np.asarray(camera.q_cam_table)), np.asarray(camera.t_cam_table)
    F, P = data.frame_ids.size, data.track_ids.size
    row = np.full((F, P), -1, np.int64)
    row[data.iframe, data.ipoint] = np.arange(data.iframe.size)
    grid = np.radians(np.arange(-179.5, 180.01, 0.5))
    grid[np.abs(grid) < 1e-9] = np.radians(0.05)
    theta, step, paired = np.zeros(F), 0.0, 0
    for j in range(1, F):
        common = [(np.sum((row[i] >= 0) & (row[j] >= 0)), i) for i in range(max(0, j - 2), j)]
        n, i = max(common)
        if n >= PAIRS_MIN_COMMON:
            both = np.flatnonzero((row[i] >= 0) & (row[j] >= 0))
            both = both[np.linspace(0, both.size - 1, min(both.size, PAIRS_MAX_POINTS)).astype(int)]
            xa, xb = x[row[i, both]], x[row[j, both]]
            cost = epipolar_cost(xa, xb, R_ct, t_ct, grid, camera.f_px)
            best = grid[int(np.argmin(cost))]
            fine = best + np.radians(np.arange(-0.5, 0.5001, 0.01))
            fine[np.abs(fine) < 1e-9] = np.radians(0.005)
            delta = fine[int(np.argmin(epipolar_cost(xa, xb, R_ct, t_ct, fine, camera.f_px)))]
            theta[j] = theta[i] + delta
            paired += 1
        else:
            theta[j] = theta[j - 1] + step
        step = theta[j] - theta[j - 1]
    return theta if 2 * paired >= F - 1 else None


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
        scenario = "sfm" if self.options.refine_camera else "sfm_known_camera"
        pa, fa, ga = recommended_masks(m, scenario, p0)
        if self.motion == "rigid":
            fa[:, 4:] = True
            fa[0] = False
            pa[0, scale_component(m, p0)] = False
            if self.options.refine_camera:
                for name in _focal_blocks(m):
                    ga[m.block(name)[1]] = True
        if self.options.refine_camera and not self.options.refine_intrinsics:
            for name in _focal_blocks(m) + (("s", "eta") if m.projection == "p2" else ()):
                ga[m.block(name)[1]] = False
        fa[np.bincount(m.iframe, minlength=frames.size) == 0] = False   # a frame nothing sees keeps its start
        m.point_active, m.frame_active, m.global_active = pa, fa, ga
        m.check_layout()
        return m, p0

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


# -- depth reversal -----------------------------------------------------------------------------------

def reflect_in_depth(model: TurntableModel, params: Params) -> Params:
    """The depth-reversed counterpart of a solution (section 10).

    Every frame's camera-frame points ``x_j`` go to ``S x_j + d`` with ``S = diag(1, 1, -1)`` and
    ``d = (0, 0, 2 z_0)``, ``z_0`` the depth of the object origin in frame 0: the reflection about
    the constant-depth plane through the object, which under orthography leaves every image
    unchanged. Frame 0 keeps its pose; the structure is ``p' = A_0^T (S x_0 + d - b_0)`` and free
    motion becomes ``A_j' = S A_j A_0^T S A_0``, ``b_j' = S b_j + d - S A_j A_0^T (b_0 + S d - S b_0)``
    (``x_j = A_j p + b_j``). A turntable cannot hold ``A_j'``, so its angles are mirrored,
    ``theta_j' = 2 theta_0 - theta_j``, and left to the re-solve.
    """
    A, b = model.cam_from_object(params)
    S = np.diag([1.0, 1.0, -1.0])
    d = np.array([0.0, 0.0, 2.0 * b[0, 2]])
    out = params.copy()
    x0 = params.points @ A[0].T + b[0]
    out.points[...] = (x0 @ S.T + d - b[0]) @ A[0]
    if model.motion == "turntable":
        out.frames[:, 0] = 2 * params.frames[0, 0] - params.frames[:, 0]
        return out
    G = np.einsum("ab,jbc,dc->jad", S, A, A[0])                   # S A_j A_0^T
    A_new = G @ S @ A[0]
    b_new = b @ S.T + d - np.einsum("jab,b->ja", G, b[0] + S @ d - S @ b[0])
    R_ct = model.R_cam_table(params)
    t_ct = model.t_cam_table(params)           # as in cam_from_object: (t_x, t_y, 1/eta) for P2
    c = model.value(params, "c")
    R_j = np.einsum("ba,jbc->jac", R_ct, A_new)
    t_j = (b_new - t_ct) @ R_ct + R_j @ c
    out.frames[:, :4] = quat_from_matrix(R_j)
    out.frames[:, 4:] = t_j
    return out


def camera_in_front(model: TurntableModel, params: Params) -> Params:
    """The exact mirror twin of a solution with a negative focal length, with a positive one.

    With the focal length free, ``x -> S x`` in the camera frame (``S = diag(1, 1, -1)``) together
    with ``f -> -f`` (P1) or ``eta -> -eta`` (P2: the reflection about the intermediate frame) leaves
    every image unchanged: the depth reversal is then exact, and only ``f > 0`` puts the camera in
    front. The twin is ``R_cam_table' = S R_cam_table S_y``, ``theta' = -theta``, points and ``c``
    reflected by ``S_y = diag(1, -1, 1)`` (table frame), ``t' = S t`` for turntable motion, and
    ``p' = S_y p``, ``A_j' = S A_j S_y``, ``b_j' = S b_j`` for free motion. Returns ``params``
    unchanged when ``f > 0``.
    """
    if model.f_px(params) > 0:
        return params
    S, S_y = np.diag([1.0, 1.0, -1.0]), np.diag([1.0, -1.0, 1.0])
    out = params.copy()
    out.points[...] = params.points @ S_y
    _, c_sl = model.block("c")
    out.globals_[c_sl] = params.globals_[c_sl] @ S_y
    if model.projection in ("p1", "opencv"):
        for name in _focal_blocks(model):
            _, f_sl = model.block(name)
            out.globals_[f_sl] = -params.globals_[f_sl]
        _, t_sl = model.block("t")
        out.globals_[t_sl] = S @ params.globals_[t_sl]
    else:
        _, e_sl = model.block("eta")
        out.globals_[e_sl] = -params.globals_[e_sl]
    R_ct = model.R_cam_table(params)
    if model.motion == "turntable":
        _, q_sl = model.block("q_cam_table")
        out.globals_[q_sl] = quat_from_matrix(S @ R_ct @ S_y)
        out.frames[:, 0] = -params.frames[:, 0]
        return out
    A, b = model.cam_from_object(params)
    t_ct = model.t_cam_table(params)
    R_j = np.einsum("ba,bc,jcd,de->jae", R_ct, S, A, S_y)
    out.frames[:, :4] = quat_from_matrix(R_j)
    out.frames[:, 4:] = ((b - t_ct) @ S) @ R_ct + R_j @ out.globals_[c_sl]     # t' = S t
    return out


def turn_to_convention(model: TurntableModel, params: Params) -> Params:
    """Turn a turntable solution about the axis so that frame 0's camera centre lies in the table's
    ``-y`` half of the ``y-z`` plane, as ``R_cam_table = Rx(tilt)`` places it (turntable-sim's
    ``make_rig``): then ``R_cam_table`` and ``t_cam_table`` read like the simulator's (``tilt_deg``,
    the angle between the axes, does not depend on the turn).

    The turn is a gauge move of turntable SfM with the camera estimated: points and ``c`` go to
    ``Rz(a) p``, ``R_cam_table`` to ``R_cam_table Rz(-a)``; every image is unchanged.
    """
    A, b = model.cam_from_object(params)
    centre = -A[0].T @ b[0]
    a = -np.pi / 2 - np.arctan2(centre[1], centre[0])
    Rz_a = rz(np.array([a]))[0]
    out = params.copy()
    out.points[...] = params.points @ Rz_a.T
    _, c_sl = model.block("c")
    out.globals_[c_sl] = Rz_a @ params.globals_[c_sl]
    _, q_sl = model.block("q_cam_table")
    out.globals_[q_sl] = quat_from_matrix(model.R_cam_table(params) @ Rz_a.T)
    return out


# -- the reconstruction ---------------------------------------------------------------------------------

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


def residual_sigma(model: TurntableModel, params: Params, rejected: np.ndarray) -> float:
    """The noise the residuals show, in units of the stated one: :func:`robust_sigma` of the
    whitened residual norms of the observations not ``rejected (N,)`` (median-based, so outliers a
    robust loss kept do not inflate it)."""
    r = model.evaluate(params, jacobians=False).residuals[~rejected]
    return robust_sigma(np.sqrt(np.einsum("nk,nk->n", r, r)), model.residual_dim)


def fitted_noise(model: TurntableModel, params: Params, rejected: np.ndarray) -> float:
    """The noise behind the residuals, in units of the stated one: :func:`residual_sigma` times
    ``sqrt(k N / (k N - n_active))`` over the ``N`` observations not ``rejected (N_model,)`` (fitted
    residuals are smaller than the noise by that factor, the degrees of freedom the engine's
    ``sigma_hat`` counts); NaN without redundancy."""
    n_residuals = model.residual_dim * int(np.sum(~rejected))
    dof = n_residuals - Layout(model).n_active
    if dof <= 0:
        return float("nan")
    return residual_sigma(model, params, rejected) * float(np.sqrt(n_residuals / dof))


def common_cost(model: TurntableModel, a, b, options: SolveOptions) -> tuple[float, float]:
    """The engine's cost ``0.5 sum rho(|r|^2)`` (``options.loss``) of engine results ``a`` and ``b``
    over the same observations.

    Without ``options.reject_sigma``: over the observations neither rejected. With it: over every
    observation, each whitened residual shortened to at most ``reject_sigma`` times the smaller
    :func:`robust_sigma` of the two (floored like the engine's pass): the truncated quadratic the
    3-sigma pass stands for, so an observation only one branch rejected counts against that branch
    at the threshold. Compared over only the observations neither rejected, a branch that rejected
    the observations contradicting it looked better (measured: a depth-reversed free-motion solve,
    30 % of the size off, kept over the right one with 3 more observations rejected)."""
    res = [model.evaluate(x.params, jacobians=False).residuals for x in (a, b)]
    if options.reject_sigma is None:
        used = ~(a.rejected | b.rejected)
        res = [r[used] for r in res]
    else:
        norms = [np.sqrt(np.einsum("nk,nk->n", r, r)) for r in res]
        sigma = min(rejection_sigma(n, model.residual_dim) for n in norms)
        cap = options.reject_sigma * sigma
        res = [r * np.minimum(1.0, cap / np.maximum(n, 1e-300))[:, None] for r, n in zip(res, norms)]
    return tuple(float(np.sum(correction(options.loss, options.loss_scale, r)[0])) for r in res)


def reflection_verdict(model: TurntableModel, direct, flipped, metrics: dict, options: SolveOptions) -> dict:
    """Which of the two depth branches (section 10) to keep, and how clearly the data decide.

    A branch with every observation in front of the camera beats one with observations behind it
    (a scene behind the camera is no solution, however well it fits). Otherwise the reflection is
    kept when its :func:`common_cost` (the same observations for both, with ``options.reject_sigma``
    what a branch rejected counted at the threshold) is lower by more than ``1e-3`` of the direct
    cost (and ``1e-8`` per observation: at zero noise both are rounding).

    Returns
    -------
    dict: ``reflected`` (bool), ``chi2_gap`` (twice the cost of the discarded branch minus the
    kept one's, over the square of the kept branch's :func:`residual_sigma`: the chi-square
    difference at the noise the residuals show, not the stated one; > 0 when the kept one fits
    better), ``behind`` and ``behind_discarded`` (observations
    behind the camera), ``gap_rel`` (RMS difference of the two structures after the best similarity,
    over the RMS distance of the kept points from their centroid) and, with truth metrics,
    ``err3d_kept`` / ``err3d_discarded``. None of the numbers when a branch is not usable.
    """
    if not (direct.usable and flipped.usable):
        return {"reflected": bool(flipped.usable)}
    behind_d, behind_f = (int(np.sum(~model.in_front(r.params))) for r in (direct, flipped))
    cost_d, cost_f = common_cost(model, direct, flipped, options)
    if (behind_d == 0) != (behind_f == 0):
        reflected = behind_f == 0
    else:
        reflected = cost_f < cost_d - max(1e-3 * cost_d, 1e-8 * model.n_observations)
    kept, other = (flipped, direct) if reflected else (direct, flipped)
    X = kept.params.points
    size = float(np.sqrt(np.mean(np.sum((X - X.mean(0)) ** 2, axis=1))))
    sigma = residual_sigma(model, kept.params, kept.rejected)
    variance = sigma ** 2 if sigma > 0 else 1.0
    out = {"reflected": bool(reflected),
           "chi2_gap": 2.0 * ((cost_d - cost_f) if reflected else (cost_f - cost_d)) / variance,
           "behind": behind_f if reflected else behind_d,
           "behind_discarded": behind_d if reflected else behind_f,
           "gap_rel": align_similarity(other.params.points, X).rms / max(size, 1e-300)}
    if "err3d_similarity" in metrics:
        out["err3d_kept"] = float(metrics["err3d_similarity"](kept.params))
        out["err3d_discarded"] = float(metrics["err3d_similarity"](other.params))
    return out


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
            probe = run(p0, options.depth_probe_iterations, None)
            res = probe
            if probe.usable:
                direct = run(probe.params, iterations, reject)
                flipped = run(reflect_in_depth(model, probe.params), iterations, reject)
                verdict = reflection_verdict(model, direct, flipped, metrics,
                                             options.solve_options(reject_sigma=reject))
                reflected = verdict["reflected"]
                res, other = (flipped, direct) if reflected else (direct, flipped)
                verdict["discarded_iterations"] = int(other.iterations)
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


def covariance_solve(model: TurntableModel, params: Params, solver: str) -> Result:
    """The engine Result at ``params`` with the covariance of ``model``'s active parameters
    (``covariance`` None and ``message`` saying why when the normal equations are singular).

    The information is that of every observation of ``model``, the rejected ones too: they are few,
    and without them a point could lose all its observations and with it the gauge it carries. The
    engine computes the covariance after one LM iteration damped to a step of nothing
    (``initial_trust_radius`` 1e-30), i.e. at ``params``.
    """
    return solve(model, params, SolveOptions(solver=solver, max_iterations=1, initial_trust_radius=1e-30,
                                             reject_sigma=None, compute_covariance=True))


def point_sigma_median(result: Result, sigma: float) -> float:
    """Median over the points of ``sqrt(trace C_i)``, ``C_i`` the marginal covariance of point ``i``
    in ``result`` (:func:`covariance_solve`), in scene units, at the noise the residuals show (the
    covariance for the stated noise times ``sigma``, :func:`fitted_noise`). ``inf`` without a
    covariance (an undetermined structure)."""
    if not result.usable or result.covariance is None:
        return float("inf")
    trace = np.trace(result.covariance.points, axis1=1, axis2=2)
    return float(np.sqrt(np.median(trace)) * sigma)


#: why a quantity of turntable SfM with the camera estimated has no standard deviation: its value
#: is set by the gauge (:func:`reconstruct.geometry.model.recommended_masks` holds point 0 and ``c``), not
#: by the data, so a sigma of it would measure the gauge's choice
CAMERA_GAUGE_REASONS = {
    "distance": "the overall scale is a gauge (the points, c and t scaled together, s and eta "
                "inversely, leave every image unchanged) and so is a shift along the axis; the "
                "value is in the unit that point 0 fixes",
    "t_cam_table": "scale and shift along the axis are gauges (see distance)",
    "c": "the object origin is a gauge: c is held at its start, not estimated",
}


def gauge_reasons(model: TurntableModel) -> dict:
    """``{quantity: why}`` for scan.json quantities whose value is a gauge choice of ``model``'s
    masks: :data:`CAMERA_GAUGE_REASONS` for turntable motion with the camera pose estimated (any of
    ``t``/``t_xy``, ``eta`` active), else none (a known camera fixes the scale; free motion holds
    frame 0 at the given camera, whose ``t_cam_table``, ``distance`` and ``c`` are then fixed, 0)."""
    if model.motion != "turntable":
        return {}
    names = ("t_xy", "eta") if model.projection == "p2" else ("t",)
    pose = any(model.global_active[model.block(b)[1]].any() for b in names)
    return dict(CAMERA_GAUGE_REASONS) if pose else {}


def scan_sigmas(model: TurntableModel, params: Params, result: Result, sigma: float) -> dict | None:
    """Standard deviations of scan.json's quantities from ``result``'s covariance at the noise
    ``sigma`` (:func:`fitted_noise`), by the delta method (:func:`reconstruct.geometry.uncertainty.
    derived_sigmas`); 0 where a quantity is fixed (the gauge frame's angle, a known camera's globals),
    None for a quantity the gauge sets (:func:`gauge_reasons`) and without a covariance.

    Returns
    -------
    dict: ``angles_deg (n_frames,)`` per model frame (free motion: of the angle about the mean axis,
    :meth:`SfmResult.angles_deg`), ``f_px``, ``pp (2,)``, ``k (2,)``, ``c (3,)``, ``t_cam_table (3,)``,
    ``tilt_deg``, ``distance``; ``gauge``: ``{quantity: why}`` for those set to None.
    """
    if not result.usable or result.covariance is None:
        return None
    d = derived_sigmas(model, params, result, sigma)
    out = {"f_px": d["f_px"], "pp": [d["cx"], d["cy"]], "k": d["dist"][:2], "c": d["c"],
           "t_cam_table": d["t"], "tilt_deg": d["tilt_deg"], "distance": d["distance"]}
    out["gauge"] = gauge_reasons(model)
    out.update(dict.fromkeys(out["gauge"]))
    if model.motion == "turntable":
        out["angles_deg"] = d["angles_deg"]
        return out
    G = Gradient(result.covariance, sigma)
    rotvec = _rotvecs(model.value(params, "q_j"))
    grad = angle_about_axis_gradient_deg(rotvec, mean_axis(rotvec))
    out["angles_deg"] = [G.sigma({("frame", "q_j", j, a): grad[j, a] for a in range(3)})
                         for j in range(model.n_frames)]
    return out


BEHIND_CAMERA, AMBIGUOUS, UNCERTAIN = "behind_camera", "ambiguous", "uncertain"
#: two depth branches whose chi-square differs by less than this are not told apart by the data
#: (9 = a 3-sigma difference for one degree of freedom)
AMBIGUOUS_CHI2 = 9.0
#: ... when their structures differ by more than this fraction of the structure's size (RMS radius);
#: below it both branches found the same solution
AMBIGUOUS_GAP_REL = 0.1
#: a structure whose points' standard deviation (``SfmResult.point_sigma``) exceeds this fraction of
#: its size is not determined by the data. Generous: on the paper's sphere test, 8 frames of 1
#: degree at 1 px (seed 0), it is 35 % with free motion (which is ``ambiguous`` there) and 26 % on the
#: turntable (it scales with the noise)
UNCERTAIN_REL = 0.5


def ambiguous(verdict: dict | None) -> bool:
    """Whether a :func:`reflection_verdict` leaves the depth undecided: the discarded branch in
    front of the camera, a different structure (``gap_rel > AMBIGUOUS_GAP_REL``) and a chi-square
    within ``AMBIGUOUS_CHI2`` of the kept one."""
    return bool(verdict and "chi2_gap" in verdict and verdict["chi2_gap"] < AMBIGUOUS_CHI2
                and verdict["gap_rel"] > AMBIGUOUS_GAP_REL and verdict["behind_discarded"] == 0)


def usability(stages: list, behind: int, point_sigma: float, size: float) -> tuple[str, str]:
    """``(status, reason)`` of a converged reconstruction: ``("ok", "")``, or why it is not usable.

    Parameters
    ----------
    stages : the stage dicts of :func:`reconstruct` (``reflection`` from :func:`reflection_verdict`).
    behind : observations behind the camera at the solution.
    point_sigma, size : :class:`SfmResult`'s, scene units.

    Returns
    -------
    ``behind_camera`` (a scene behind the camera is no solution), ``ambiguous`` (a depth check of a
    stage not ``superseded`` is :func:`ambiguous`),
    ``uncertain`` (``point_sigma > UNCERTAIN_REL * size``; NaN passes), in that order, else ``ok``.
    """
    if behind:
        return BEHIND_CAMERA, f"{behind} observations behind the camera"
    for k, s in enumerate(stages):
        v = s.get("reflection")
        if not s.get("superseded") and ambiguous(v):
            return AMBIGUOUS, (f"ambiguous depth: in stage {k} ({s['n_frames']} frames) a depth-reversed "
                               f"structure {100 * v['gap_rel']:.0f} % of the size away fits the tracks as "
                               f"well (chi-square {v['chi2_gap']:.2g} apart, < {AMBIGUOUS_CHI2:g}); more "
                               f"rotation or a wider view would decide it")
    if point_sigma > UNCERTAIN_REL * size:
        return UNCERTAIN, (f"uncertain: the points' standard deviation {point_sigma:.3g} is "
                           f"{100 * point_sigma / size:.0f} % of the structure's size {size:.3g} "
                           f"(> {100 * UNCERTAIN_REL:g} %)")
    return OK, ""


def check_start(start, state: "_Problem") -> None:
    """Raise ``ValueError`` unless ``start`` has the layout of the all-frames model of ``state``."""
    if not isinstance(start, Params):
        raise ValueError(f"start must be reconstruct.geometry.problem.Params, got {type(start).__name__}")
    want = state.params
    for name in ("points", "frames", "globals_"):
        a, b = np.asarray(getattr(start, name)), getattr(want, name)
        if a.shape != b.shape or not np.all(np.isfinite(a)):
            raise ValueError(f"start.{name} must be a finite {b.shape} array (the numbering of "
                             f"reconstruct.scan.sfm.compact, e.g. reconstruct.scan.initialise.initial_params), "
                             f"got shape {a.shape}")


def reconstruct(tracks: Tracks, camera: Camera, options: SfmOptions | None = None,
                truth_points=None, sqrt_info=None, start: Params | None = None) -> SfmResult:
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
    SfmResult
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
    base = SfmResult("", "", tracks, camera, options, truth_points=truth_points)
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
               disable=not (options.progress and len(sizes) > 1))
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
    m_final = state.model(np.arange(F), pts_sorted, obs)
    m_final.point_active, m_final.frame_active, m_final.global_active = (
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
    return SfmResult(status, "; ".join(notes), tracks, camera,
                     options, m_final, params, data.frame_ids, data.track_ids[pts_sorted], data.rows[obs],
                     rejected.copy(), history, offset, stages, reversals, truth_points,
                     int(state.point_bad.sum()), base.angle_start, point_sigma, size,
                     scan_sigmas(m_final, params, cov, noise))
