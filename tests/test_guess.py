"""The camera guess whatever the image's roll (reconstruct.scan.guess, issue 14)."""

import numpy as np

from reconstruct.features.tracks import Tracks
from reconstruct.geometry.rotations import quat_to_matrix
from reconstruct.scan.guess import guess_rolls_deg, motion_direction_deg, rolled
from reconstruct.geometry.rig import Camera
from turntable_sim.presets import simulate


def turning_tracks(roll_deg):
    """The simulated sphere turning on a table, its images turned by ``roll_deg`` about their
    centre (as a camera rolled about its optical axis sees it)."""
    sim = simulate("object", "szeliski93-sphere", tracks_only=True, noise=0.3, seed=2, frames=12,
                   step_deg=5.0)
    t, T = sim.tracks, sim.truth
    centre = np.array(T["K"])[:2, 2]
    a = np.radians(roll_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    uv = (t[:, 2:4] - centre) @ R.T + centre
    return Tracks(t[:, 0].astype(np.int64), t[:, 1].astype(np.int64), uv), T


def test_the_tracks_main_motion_turns_with_the_image():
    upright, _ = turning_tracks(0.0)
    base = motion_direction_deg(upright)
    assert abs(base) < 10          # an upright turntable moves its points across the image
    for roll in (30.0, -60.0, 90.0):
        tracks, _ = turning_tracks(roll)
        d = (motion_direction_deg(tracks) - base - roll + 90) % 180 - 90
        assert abs(d) < 1e-6       # a rotation of the image turns every displacement alike


def test_a_rolled_camera_turns_the_image_of_the_axis_by_the_roll():
    cam = Camera.guess((640, 480))
    R0 = quat_to_matrix(np.array(cam.q_cam_table))
    R1 = quat_to_matrix(np.array(rolled(cam, 90.0).q_cam_table))
    # the table's z axis in the image: up (-v) for the guess, turned by 90 deg to +u
    axis0, axis1 = R0[:2, 2], R1[:2, 2]
    assert axis0[1] < 0 and abs(axis0[0]) < 1e-12
    np.testing.assert_allclose(axis1 / np.linalg.norm(axis1), [-axis0[1] / np.linalg.norm(axis0), 0],
                               atol=1e-12)
    assert rolled(cam, 90.0).t_cam_table[2] == cam.t_cam_table[2]


def test_rolls_tried_start_with_the_documented_guess():
    upright, _ = turning_tracks(0.0)
    rolls = guess_rolls_deg(upright)       # the guess, then the axis' other sense (upside down)
    assert rolls[0] == 0.0 and len(rolls) == 2 and abs(abs(rolls[1]) - 180) < 10
    sideways, _ = turning_tracks(90.0)
    rolls = guess_rolls_deg(sideways)
    assert rolls[0] == 0.0 and len(rolls) == 3
    assert sorted(abs(abs(r) - 90) for r in rolls[1:])[1] < 10
