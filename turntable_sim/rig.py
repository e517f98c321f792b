"""Turntable rigs: camera intrinsics, camera pose, object offset and per-frame motion.

The simulator's own, deliberately independent camera formulation: a standard pinhole
``K [R | t]`` with OpenCV distortion ``(k1, k2, p1, p2, k3)``, projected with ``cv2.projectPoints``.
Frames follow ``docs/conventions.md``::

    p_in_table = Rz(theta_j) (p_in_obj - c) + t_j
    p_in_cam   = R_cam_table p_in_table + t_cam_table

so the camera pose of frame ``j`` seen from the object is
``R_cam_obj = R_cam_table Rz(theta_j)`` and
``t_cam_obj = R_cam_table (t_j - Rz(theta_j) c) + t_cam_table``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MOTIONS = ("turntable", "general", "translation")


def rot_z(theta_rad: float) -> np.ndarray:
    """Rotation about +z by ``theta_rad`` (counter-clockwise seen from +z), shape (3, 3)."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(alpha_rad: float) -> np.ndarray:
    """Rotation about +x by ``alpha_rad``, shape (3, 3)."""
    c, s = np.cos(alpha_rad), np.sin(alpha_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix (Hamilton, active).

    Parameters
    ----------
    R : (3, 3) rotation matrix.

    Returns
    -------
    (4,) array ``(w, x, y, z)`` such that ``R`` equals
    ``scipy.spatial.transform.Rotation.from_quat([x, y, z, w]).as_matrix()``.
    """
    R = np.asarray(R, float)
    if R.shape != (3, 3):
        raise ValueError(f"R must have shape (3, 3), got {R.shape}")
    tr = np.trace(R)
    # Shepperd's method: branch on the largest diagonal term for numerical stability.
    cands = np.array([tr, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(cands))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def tilt_deg_of(R: np.ndarray) -> float:
    """Angle between the optical axis and the table axis, ``acos(R[2, 2])`` in degrees.

    Unchanged by a turn of the table frame about its axis (``R Rz(phi)``); for ``R = Rx(tilt)`` and
    for the paper's Table 1 quaternion (axis in the table plane) it equals the rotation angle of ``R``.
    """
    return float(np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0))))


@dataclass
class Rig:
    """A camera looking at a turntable, plus the motion of every frame.

    Attributes
    ----------
    K : (3, 3) camera matrix in pixels, ``[[f, 0, cx], [0, f, cy], [0, 0, 1]]``.
    image_size : (W, H) in pixels.
    dist : (5,) OpenCV distortion ``(k1, k2, p1, p2, k3)``.
    R_cam_table : (3, 3) rotation, table frame to camera frame.
    t_cam_table : (3,) the table origin in the camera frame, scene units.
    c : (3,) the object-frame point on the rotation axis at the table origin, scene units.
    angles_deg : (n_frames,) turntable angle ``theta_j`` of each frame, degrees.
    t_frames : (n_frames, 3) per-frame translation ``t_j`` in the table frame (zero on a turntable).
    motion : {"turntable", "general", "translation"}
    """

    K: np.ndarray
    image_size: tuple
    dist: np.ndarray
    R_cam_table: np.ndarray
    t_cam_table: np.ndarray
    c: np.ndarray
    angles_deg: np.ndarray
    t_frames: np.ndarray
    motion: str = "turntable"

    def __post_init__(self):
        self.K = np.asarray(self.K, float)
        self.dist = np.asarray(self.dist, float).reshape(-1)
        self.R_cam_table = np.asarray(self.R_cam_table, float)
        self.t_cam_table = np.asarray(self.t_cam_table, float).reshape(-1)
        self.c = np.asarray(self.c, float).reshape(-1)
        self.angles_deg = np.asarray(self.angles_deg, float).reshape(-1)
        self.t_frames = np.asarray(self.t_frames, float)
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        if self.K.shape != (3, 3) or self.K[2, 2] != 1 or self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ValueError(f"K must be a (3, 3) camera matrix with positive focal lengths and "
                             f"K[2, 2] = 1, got {self.K.tolist()}")
        if self.image_size[0] < 8 or self.image_size[1] < 8:
            raise ValueError(f"image_size must be (W, H) with W, H >= 8, got {self.image_size}")
        if self.dist.shape != (5,) or not np.all(np.isfinite(self.dist)):
            raise ValueError(f"dist must be 5 finite numbers (k1, k2, p1, p2, k3), got {self.dist}")
        R = self.R_cam_table
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9) \
                or np.linalg.det(R) < 0:
            raise ValueError("R_cam_table must be a (3, 3) rotation matrix")
        for name, v in (("t_cam_table", self.t_cam_table), ("c", self.c)):
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be 3 finite numbers, got {v}")
        n = self.angles_deg.shape[0]
        if n < 1 or not np.all(np.isfinite(self.angles_deg)):
            raise ValueError(f"angles_deg must hold at least one finite angle, got {self.angles_deg}")
        if self.t_frames.shape != (n, 3) or not np.all(np.isfinite(self.t_frames)):
            raise ValueError(f"t_frames must have shape ({n}, 3), got {self.t_frames.shape}")
        if self.motion not in MOTIONS:
            raise ValueError(f"motion must be one of {MOTIONS}, got {self.motion!r}")

    @property
    def n_frames(self) -> int:
        return int(self.angles_deg.shape[0])

    @property
    def tilt_deg(self) -> float:
        return tilt_deg_of(self.R_cam_table)

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(self.t_cam_table))

    def pose_cam_obj(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """``(R_cam_obj (3, 3), t_cam_obj (3,))`` of frame ``j``: ``p_in_cam = R p_in_obj + t``."""
        Rz = rot_z(np.radians(self.angles_deg[j]))
        R_cam_obj = self.R_cam_table @ Rz
        t_cam_obj = self.R_cam_table @ (self.t_frames[j] - Rz @ self.c) + self.t_cam_table
        return R_cam_obj, t_cam_obj

    def camera_centre_in_obj(self, j: int) -> np.ndarray:
        """Camera centre of frame ``j`` in the object frame, (3,)."""
        R, t = self.pose_cam_obj(j)
        return -R.T @ t

    def camera_centre_in_table(self) -> np.ndarray:
        """Camera centre in the table frame, (3,)."""
        return -self.R_cam_table.T @ self.t_cam_table

    def points_in_cam(self, points_in_obj: np.ndarray, j: int) -> np.ndarray:
        """Object points ``(n, 3)`` in the camera frame of frame ``j``, ``(n, 3)``."""
        R, t = self.pose_cam_obj(j)
        return np.asarray(points_in_obj, float) @ R.T + t

    def project(self, points_in_obj: np.ndarray, j: int) -> np.ndarray:
        """Pixel coordinates ``(n, 2)`` of object points ``(n, 3)`` in frame ``j``.

        Uses ``cv2.projectPoints`` (pinhole plus OpenCV distortion); pixel origin at the centre of
        the top-left pixel. Points behind the camera are projected all the same: check depth with
        :meth:`points_in_cam`.
        """
        pts = np.ascontiguousarray(np.asarray(points_in_obj, float).reshape(-1, 3))
        if pts.shape[0] == 0:
            return np.zeros((0, 2))
        R, t = self.pose_cam_obj(j)
        rvec, _ = cv2.Rodrigues(R)
        uv, _ = cv2.projectPoints(pts, rvec, t.reshape(3, 1), self.K, self.dist)
        return uv.reshape(-1, 2)


def uniform_angles_deg(n_frames: int, step_deg: float, start_deg: float = 0.0,
                       jitter_deg: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """Angles ``start + j * step`` (+ Gaussian jitter of std ``jitter_deg``), (n_frames,) degrees."""
    if n_frames < 1:
        raise ValueError(f"the number of frames must be >= 1, got {n_frames}")
    if jitter_deg < 0:
        raise ValueError(f"jitter_deg must be >= 0, got {jitter_deg}")
    angles = start_deg + step_deg * np.arange(n_frames, dtype=float)
    if jitter_deg > 0:
        if rng is None:
            raise ValueError("jitter_deg > 0 needs a random generator rng")
        angles = angles + rng.normal(0.0, jitter_deg, n_frames)
    return angles


def make_rig(f_px: float, image_size=(640, 480), tilt_deg: float = 135.0, distance: float = 1000.0,
             angles_deg=(0.0,), c=(0.0, 0.0, 0.0), pp=None, dist=(0.0,) * 5,
             motion: str = "turntable", dt_per_frame=(0.0, 0.0, 0.0), aim_in_table=(0.0, 0.0, 0.0)) -> Rig:
    """A rig whose camera, tilted by ``tilt_deg`` about its x axis, looks at ``aim_in_table``.

    Parameters
    ----------
    f_px : focal length in pixels (square pixels).
    image_size : (W, H) pixels.
    tilt_deg : rotation angle of ``R_cam_table = Rx(tilt)``; 90 looks horizontally, 135 looks down
        at 45 degrees (camera 45 degrees above the table plane), 180 straight down.
    distance : distance from the camera centre to ``aim_in_table`` (scene units). With the default
        aim point (the table origin) this is ``|t_cam_table|``.
    angles_deg : (n_frames,) turntable angles in degrees.
    c : (3,) object offset (the object point on the axis at the table origin).
    pp : (cx, cy) principal point in pixels; default the image centre ``((W-1)/2, (H-1)/2)``.
    dist : (5,) OpenCV distortion ``(k1, k2, p1, p2, k3)``.
    motion : "turntable" (``t_j = 0``), "general" (``theta_j`` and ``t_j = j * dt_per_frame``) or
        "translation" (``theta_j = 0`` and ``t_j = j * dt_per_frame``).
    dt_per_frame : (3,) translation step of the object per frame in the table frame (scene units).
    aim_in_table : (3,) table-frame point on the optical axis.
    """
    W, H = int(image_size[0]), int(image_size[1])
    if not np.isfinite(f_px) or f_px <= 0:
        raise ValueError(f"f_px must be a positive number of pixels, got {f_px}")
    if not np.isfinite(distance) or distance <= 0:
        raise ValueError(f"distance must be positive, got {distance}")
    if not np.isfinite(tilt_deg):
        raise ValueError(f"tilt_deg must be finite, got {tilt_deg}")
    cx, cy = ((W - 1) / 2.0, (H - 1) / 2.0) if pp is None else (float(pp[0]), float(pp[1]))
    K = np.array([[f_px, 0.0, cx], [0.0, f_px, cy], [0.0, 0.0, 1.0]])
    R_cam_table = rot_x(np.radians(tilt_deg))
    aim = np.asarray(aim_in_table, float).reshape(3)
    # The aim point sits at depth `distance` on the optical axis: R aim + t = (0, 0, distance).
    t_cam_table = np.array([0.0, 0.0, float(distance)]) - R_cam_table @ aim
    angles = np.asarray(angles_deg, float).reshape(-1)
    n = angles.shape[0]
    if motion not in MOTIONS:
        raise ValueError(f"motion must be one of {MOTIONS}, got {motion!r}")
    dt = np.asarray(dt_per_frame, float).reshape(3)
    if motion == "turntable":
        t_frames = np.zeros((n, 3))
    else:
        t_frames = np.arange(n, dtype=float)[:, None] * dt[None, :]
    if motion == "translation":
        angles = np.zeros(n)
    return Rig(K=K, image_size=(W, H), dist=np.asarray(dist, float), R_cam_table=R_cam_table,
               t_cam_table=t_cam_table, c=np.asarray(c, float), angles_deg=angles, t_frames=t_frames,
               motion=motion)
