"""calib.detect + calib.grid on turntable_sim's images: the two agree on pixels, frames and labels."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.detect import ellipse_centres_px
from calib.grid import track_images
from calib.target import DotGrid
from turntable_sim.presets import simulate


def truth_h(truth, j):
    """H_img_obj of frame j from truth.json: p_cam = R_cam_table Rz(theta_j)(p - c) + t."""
    K, R, t = (np.array(truth[k], float) for k in ("K", "R_cam_table", "t"))
    Rz = Rotation.from_euler("z", truth["angles_deg"][j], degrees=True).as_matrix()
    M = R @ Rz
    return K @ np.c_[M[:, 0], M[:, 1], t - M @ np.array(truth["c"], float)]


@pytest.mark.parametrize("overrides", [
    dict(frames=4, step_deg=90.0 / 48),  # the paper's setup: 27.9 deg above the table, f 1536
    dict(frames=4, step_deg=15.0, tilt_deg=135.0, f_px=900.0, c=(10.0, -5.0, 0.0)),
])
def test_simulated_sequence_is_labelled_like_the_truth(overrides):
    sim = simulate("grid", seed=2, **overrides)
    g = sim.truth["grid"]
    target = DotGrid(g["rows"], g["cols"], g["pitch"], g["dot_diameter"])
    labels, _ = track_images(sim.images, target, radius_range_px=(2.0, 20.0))
    assert labels[0].status == "found" and all(lab.found for lab in labels)
    xy = target.points_in_obj()[:, :2]
    for j, lab in enumerate(labels):
        assert lab.n_labelled == target.n_dots
        # same index convention and object frame as the simulator: label i is truth point i (the
        # simulator's frame 0 has +x to the right, so the first-frame rule picks its labelling)
        truth_centroids = np.array(sim.truth["centroids_px"][j], float)
        err = np.linalg.norm(lab.uv - truth_centroids, axis=1)
        # noise 2 grey levels, blur 0.7 px, dots 2.5-5 px in radius whose sheet ends 2-3 px beyond
        # the outer ones: measured RMS 0.02-0.04 px, max < 0.1 px
        assert np.sqrt(np.mean(err ** 2)) < 0.05 and err.max() < 0.15
        # the simulator's centroids are our closed-form ellipse centres
        np.testing.assert_allclose(ellipse_centres_px(truth_h(sim.truth, j), xy,
                                                      target.dot_radius_mm),
                                   truth_centroids, atol=1e-6)  # both analytic
