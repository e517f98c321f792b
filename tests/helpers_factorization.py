"""Shared helpers of the factorisation tests (imported as ``from helpers_factorization import ...``;
``tests`` is on ``sys.path`` through setup.cfg's ``pythonpath``, so this works under every pytest
import mode)."""

import numpy as np
from scipy.spatial.transform import Rotation


def perspective_scene(seed, n_images=8, n_points=30, n_lines=12, t_max=1.2, rot_deg=5.0,
                      sigma=0.0, planar_centres=False):
    """Camera 0 at the origin; points and segment endpoints 8..12 deep with |x/z|, |y/z| < 0.3
    (a 0.6 rad field of view); camera centres within +-t_max (|T|/Z_min <= 0.26 for 1.2) and
    rotations of ~rot_deg. Lines passing within 5 of the reference centre (pointing at the
    camera) are redrawn. ``sigma`` is the image noise in calibrated units (1e-3 ~ 1 px at
    f = 1000 px)."""
    rng = np.random.default_rng(seed)

    def sample(k):
        z = rng.uniform(8, 12, k)
        return np.stack([rng.uniform(-0.3, 0.3, k) * z, rng.uniform(-0.3, 0.3, k) * z, z], -1)

    Q = sample(n_points)
    L1, L2 = np.zeros((0, 3)), np.zeros((0, 3))
    while len(L1) < n_lines:
        a, b = sample(1), sample(1)
        d = (b - a) / np.linalg.norm(b - a)
        if np.linalg.norm(a - (a @ d.T) * d) > 5:
            L1, L2 = np.vstack([L1, a]), np.vstack([L2, b])
    T = np.vstack([np.zeros(3), rng.uniform(-t_max, t_max, (n_images - 1, 3))])
    if planar_centres:
        T[:, 2] = 0.0
    w = np.radians(rot_deg) * rng.normal(size=(n_images - 1, 3)) / np.sqrt(3)
    R = np.vstack([np.eye(3)[None], Rotation.from_rotvec(w).as_matrix()])

    def project(X):
        p = np.einsum("fij,fpj->fpi", R, X[None] - T[:, None])
        return p[..., :2] / p[..., 2:]

    q, seg = project(Q), np.stack([project(L1), project(L2)], axis=2)
    q = q + rng.normal(0, sigma, q.shape)
    seg = seg + rng.normal(0, sigma, seg.shape)
    return q, seg, dict(Q=Q, L1=L1, L2=L2, T=T, R=R)
