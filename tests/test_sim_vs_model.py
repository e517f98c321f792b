"""Pins the simulator's independent pinhole (cv2.projectPoints) to the estimator's forward model
(reconstruct.geometry.model.TurntableModel): the same truth must give the same pixels."""

import numpy as np
import pytest

from reconstruct.geometry.model import TurntableModel
from turntable_sim.presets import simulate


def _model_pixels(truth, tracks, motion):
    ipoint, iframe = tracks[:, 1].astype(int), tracks[:, 0].astype(int)
    F = len(truth["angles_deg"])
    model = TurntableModel(ipoint, iframe, tracks[:, 2:], n_points=len(truth["points"]), n_frames=F,
                           motion=motion)
    theta = np.radians(truth["angles_deg"])
    frames = {"theta": theta} if motion == "turntable" else {
        "q_j": np.column_stack([np.cos(theta / 2), 0 * theta, 0 * theta, np.sin(theta / 2)]),
        "t_j": np.array(truth["t_frames"])}
    K, dist = np.array(truth["K"]), np.array(truth["dist"])
    params = model.initial_params(xyz=np.array(truth["points"]), q_cam_table=truth["q_cam_table"],
                                  c=truth["c"], t=truth["t"], f=K[0, 0], pp=K[:2, 2], k=dist[:2],
                                  **frames)
    return model, params


@pytest.mark.parametrize("scene, preset, motion, extra", [
    ("grid", "szeliski93-calib", "turntable", dict(c=(3.0, -2.0, 0.0), dist=(-0.25, 0.08, 0, 0, 0))),
    ("object", "szeliski93-sphere", "turntable", dict(c=(5.0, 8.0, -3.0), start_deg=40.0)),
    ("object", "szeliski93-sphere-general", "rigid", dict(dist=(0.1, -0.02, 0, 0, 0))),
])
def test_simulator_and_model_project_identically(scene, preset, motion, extra):
    sim = simulate(scene, preset, frames=5, tracks_only=True, seed=1, **extra)
    model, params = _model_pixels(sim.truth, sim.tracks, motion)
    # 1e-8 px: two double-precision evaluations of the same projection (distortion included).
    np.testing.assert_allclose(model.project(params), sim.tracks[:, 2:], atol=1e-8)
    assert abs(model.tilt_deg(params) - sim.truth["tilt_deg"]) < 1e-9
    assert abs(model.distance(params) - sim.truth["distance"]) < 1e-9
