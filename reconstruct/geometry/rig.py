"""The turntable rig: pinhole intrinsics, radial distortion and the table-to-camera pose (:class:`Camera`),
read from calib.json or guessed from the image size."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
    source : str, where the camera came from (``"calib.json"``, ``"guess"``, ``"truth"``).
    """

    f_px: float
    pp: tuple
    q_cam_table: tuple
    t_cam_table: tuple
    k: tuple = (0.0, 0.0)
    image_size: tuple | None = None
    source: str = "given"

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

    @classmethod
    def from_calib_json(cls, calib: dict) -> "Camera":
        """The camera of a ``calib.json`` dict (docs/calibrate-camera.md: ``K``, ``dist``,
        ``q_cam_table``, ``t``, ``image_size``). Tangential and ``k3`` distortion must be zero (the
        model has ``k1, k2`` only). Any field of the wrong type or shape raises ``ValueError``
        naming it."""
        if not isinstance(calib, dict):
            raise ValueError(f"calib.json must hold a JSON object, got {type(calib).__name__}")
        missing = [k for k in ("K", "q_cam_table", "t") if k not in calib or calib[k] is None]
        if missing:
            raise ValueError(f"calib.json lacks {missing} (is it a usable calibration?)")
        K = _field(calib, "K", (3, 3))
        if abs(K[0, 0] - K[1, 1]) > 1e-9 * abs(K[0, 0]) or K[0, 1] != 0 or np.any(K[2] != (0, 0, 1)):
            raise ValueError("calib.json K must be [[f, 0, cx], [0, f, cy], [0, 0, 1]] (square pixels, "
                             "no skew)")
        dist = np.zeros(5)
        if calib.get("dist") is not None:
            d = _field(calib, "dist", None).ravel()
            if d.size > 5:
                raise ValueError(f"calib.json dist must hold at most 5 numbers, got {d.size}")
            dist[:d.size] = d
        if np.any(dist[2:] != 0):
            raise ValueError("calib.json dist has tangential or k3 terms; the model supports k1, k2 only")
        size = calib.get("image_size")
        if size is not None:
            v = _field(calib, "image_size", (2,))
            if np.any(v != np.round(v)) or np.any(v < 1):
                raise ValueError(f"calib.json image_size must be two positive integers, got {size!r}")
            size = (int(v[0]), int(v[1]))
        return cls(float(K[0, 0]), (K[0, 2], K[1, 2]), tuple(_field(calib, "q_cam_table", (4,))),
                   tuple(_field(calib, "t", (3,))), (dist[0], dist[1]), size, "calib.json")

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
        return {"f_px": self.f_px, "pp": list(self.pp), "q_cam_table": list(self.q_cam_table),
                "t_cam_table": list(self.t_cam_table), "k": list(self.k),
                "image_size": None if self.image_size is None else list(self.image_size),
                "source": self.source}
