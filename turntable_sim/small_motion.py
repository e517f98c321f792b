"""Small-motion sequences of a free camera looking at a textured sphere (ray-traced, exact).

For the direct (intensity-based) factorisation of Oliensis and Werman (section 3.4), which needs
image motions of a few pixels rather than a turntable's large steps. Numpy and OpenCV only, like
the rest of the simulator.
"""

from __future__ import annotations

import cv2
import numpy as np

#: camera matrix of the 160 x 120 images (0.8 x 0.6 rad field of view)
K_SPHERE = np.array([[200.0, 0.0, 79.5], [0.0, 200.0, 59.5], [0.0, 0.0, 1.0]])


def textured_sphere_sequence(seed: int, n_images: int = 8, t_max: float = 0.06, rot_deg: float = 0.5,
                             noise: float = 0.0, size=(120, 160), K: np.ndarray = K_SPHERE,
                             planar_centres: bool = False):
    """Images of a sphere (centre depth 12, radius 7: it fills the 0.8 x 0.6 rad field of view,
    depths 5..~8) with a solid texture of 12 plane waves of wavelength 0.6..1.5 (15..60 px where
    the surface faces the camera, less towards the rim), camera centres within ``+-t_max`` and
    rotations of ~``rot_deg``. Exact: each pixel is the texture at its ray's hit (band-limited
    enough to need no anti-aliasing); ``noise`` is Gaussian, intensity units (the texture spans
    ~0..1). Image 0 is the reference (identity rotation, centre at the origin).

    Parameters
    ----------
    seed : seed of the texture, motion and noise.
    n_images : number of images.
    size : (h, w) pixels.
    K : (3, 3) camera matrix.
    planar_centres : put every camera centre in the plane z = 0 (a degenerate configuration).

    Returns
    -------
    images : (n_images, h, w) float intensities.
    truth : dict with ``T`` (n_images, 3) camera centres in the reference frame, ``R``
        (n_images, 3, 3) rotations (reference to camera), ``zeta`` (h, w) inverse depth map of the
        reference image.
    """
    rng = np.random.default_rng(seed)
    centre, radius = np.array([0.0, 0.0, 12.0]), 7.0
    k_dirs = rng.normal(size=(12, 3))
    k = k_dirs / np.linalg.norm(k_dirs, axis=1, keepdims=True) * (
        2 * np.pi / rng.uniform(0.6, 1.5, 12))[:, None]
    phase, amp = rng.uniform(0, 2 * np.pi, 12), rng.uniform(0.5, 1.0, 12) / 12
    T = np.vstack([np.zeros(3), rng.uniform(-t_max, t_max, (n_images - 1, 3))])
    if planar_centres:
        T[:, 2] = 0.0
    w = np.radians(rot_deg) * rng.normal(size=(n_images - 1, 3)) / np.sqrt(3)
    R = np.stack([np.eye(3)] + [cv2.Rodrigues(wi.reshape(3, 1))[0] for wi in w])
    v, u = np.mgrid[:size[0], :size[1]].astype(float)
    rays = np.linalg.solve(K, np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3).T).T
    images = []
    for Ri, Ti in zip(R, T):
        d = rays @ Ri  # R^T ray, in the reference frame
        oc = Ti - centre
        b = d @ oc
        disc = b ** 2 - np.sum(d * d, 1) * (oc @ oc - radius ** 2)
        if np.any(disc <= 0):
            raise ValueError("a ray misses the sphere")
        t = (-b - np.sqrt(disc)) / np.sum(d * d, 1)
        X = Ti + t[:, None] * d
        images.append((0.5 + np.cos(X @ k.T + phase) @ amp).reshape(size))
        if len(images) == 1:
            zeta = (1 / X[:, 2]).reshape(size)
    images = np.array(images) + rng.normal(0, noise, (n_images,) + tuple(size))
    return images, dict(T=T, R=R, zeta=zeta)
