"""The turntable rig: pinhole intrinsics, radial distortion and the table-to-camera pose (:class:`Camera`),
read from calib.json or guessed from the image size."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruct.geometry import cameras
from reconstruct.geometry.model import look_at
from reconstruct.geometry.rotations import quat_from_matrix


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
