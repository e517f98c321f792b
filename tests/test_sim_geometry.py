"""Simulator geometry: projection against hand computation, frames, quaternions, ellipse centres."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from turntable_sim.conic import ellipse_centres_px, plane_homography
from turntable_sim.rig import make_rig, quat_from_matrix, rot_z, tilt_deg_of
from turntable_sim.scenes import GridSpec


def test_project_points_matches_hand_computation_for_one_point():
    rig = make_rig(f_px=1000.0, image_size=(640, 480), tilt_deg=120.0, distance=500.0,
                   angles_deg=[30.0], c=(5.0, -3.0, 2.0), pp=(321.0, 242.5),
                   dist=(-0.2, 0.05, 0.001, -0.002, 0.01))
    p_obj = np.array([40.0, 25.0, 10.0])
    # By hand, following docs/conventions.md step by step.
    th = np.radians(30.0)
    p_table = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]]) @ (p_obj - [5.0, -3.0, 2.0])
    a = np.radians(120.0)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    t = np.array([0.0, 0.0, 500.0])
    X, Y, Z = R @ p_table + t
    x, y = X / Z, Y / Z
    k1, k2, p1, p2, k3 = -0.2, 0.05, 0.001, -0.002, 0.01
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    hand = np.array([1000.0 * xd + 321.0, 1000.0 * yd + 242.5])
    # 1e-9 px: both are double-precision evaluations of the same closed form.
    np.testing.assert_allclose(rig.project(p_obj[None], 0)[0], hand, atol=1e-9)


def test_turntable_turns_counter_clockwise_seen_from_above():
    rig = make_rig(f_px=800.0, tilt_deg=180.0, distance=1000.0, angles_deg=[0.0, 90.0])
    p = np.array([[10.0, 0.0, 0.0]])
    # Straight down (tilt 180 = Rx(pi)): table x -> image +u, table y -> image -v.
    uv0, uv90 = rig.project(p, 0)[0], rig.project(p, 1)[0]
    cx, cy = rig.K[0, 2], rig.K[1, 2]
    assert uv0[0] > cx and abs(uv0[1] - cy) < 1e-9      # the point starts on +x
    assert abs(uv90[0] - cx) < 1e-9 and uv90[1] < cy    # a quarter turn later it is on +y
    np.testing.assert_allclose(rot_z(np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


@pytest.mark.parametrize("seed", range(5))
def test_quaternion_matches_scipy(seed):
    R = Rotation.random(random_state=seed).as_matrix()
    q = quat_from_matrix(R)
    w, x, y, z = q
    # 1e-12: Shepperd's method is exact up to rounding.
    np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), R, atol=1e-12)
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-14


def test_tilt_and_distance_follow_the_paper_table1_meaning():
    rig = make_rig(f_px=1536.0, tilt_deg=117.9, distance=59.4 * 25.4)
    assert abs(rig.tilt_deg - 117.9) < 1e-9       # rounding only
    assert abs(rig.distance - 1508.76) < 1e-9
    w = quat_from_matrix(rig.R_cam_table)[0]
    assert abs(w - np.cos(np.radians(117.9) / 2)) < 1e-12
    # The paper's estimated quaternion [0.536, (0.844, -0.022, 0)] has its axis in the table plane, so
    # the angle between the axes equals its rotation angle 2 acos(0.536) ~ 115.2 deg.
    R_paper = Rotation.from_quat(np.array([0.844, -0.022, 0.0, 0.536]) / np.linalg.norm([0.536, 0.844, -0.022])).as_matrix()
    assert abs(tilt_deg_of(R_paper) - 115.2) < 0.1   # Table 1 prints 115.2 deg, rounded to 0.1


def test_camera_above_table_at_45_degrees_for_tilt_135():
    rig = make_rig(f_px=900.0, tilt_deg=135.0, distance=1000.0)
    C = rig.camera_centre_in_table()
    elevation = np.degrees(np.arctan2(C[2], np.hypot(C[0], C[1])))
    assert abs(elevation - 45.0) < 1e-9


def _polygon_centroid(uv):
    """Area centroid of a closed polygon (Green's theorem)."""
    x, y = uv[:, 0], uv[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    A = cross.sum() / 2
    return np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6 * A)


def test_ellipse_centre_equals_area_centroid_of_the_projected_circle():
    # Independent route: project 20000 rim points with cv2.projectPoints, take the polygon's
    # area centroid; compare with the conic centre, for every dot of an oblique grid.
    grid = GridSpec(rows=3, cols=3, pitch=19.0, dot_diameter=12.0, margin=10.0)
    rig = make_rig(f_px=1500.0, tilt_deg=110.0, distance=300.0, angles_deg=[25.0], c=(7.0, -4.0, 0.0))
    R, t = rig.pose_cam_obj(0)
    cents = ellipse_centres_px(plane_homography(rig.K, R, t), grid.points()[:, :2], grid.radius)
    phi = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
    for p, c in zip(grid.points(), cents):
        rim = p + grid.radius * np.column_stack([np.cos(phi), np.sin(phi), 0 * phi])
        # 1e-6 px: the inscribed 20000-gon's centroid differs from the ellipse's by O(n^-2).
        np.testing.assert_allclose(_polygon_centroid(rig.project(rim, 0)), c, atol=1e-6)


def test_eccentricity_bias_matches_closed_form():
    # A dot of radius r at depth Z on the optical axis, plane tilted by alpha: by symmetry the
    # ellipse centre is the midpoint of the images of the diameter in the tilt plane,
    # v = -f r^2 sin(a) cos(a) / (Z^2 - r^2 sin^2 a) away from the projected centre, u unbiased.
    f, Z, r, alpha = 800.0, 200.0, 5.0, np.radians(135.0)
    rig = make_rig(f_px=f, tilt_deg=135.0, distance=Z)
    R, t = rig.pose_cam_obj(0)
    c = ellipse_centres_px(plane_homography(rig.K, R, t), np.zeros((1, 2)), r)[0]
    centre = rig.project(np.zeros((1, 3)), 0)[0]
    expected = -f * r * r * np.sin(alpha) * np.cos(alpha) / (Z * Z - r * r * np.sin(alpha) ** 2)
    assert abs(expected - 0.2500781) < 1e-6       # the number itself, about a quarter pixel
    np.testing.assert_allclose(c - centre, [0.0, expected], atol=1e-10)  # rounding only


def test_bad_rig_inputs_raise_value_error():
    with pytest.raises(ValueError, match="f_px"):
        make_rig(f_px=-1.0)
    with pytest.raises(ValueError, match="dist"):
        make_rig(f_px=100.0, dist=(0.1, 0.0))
    with pytest.raises(ValueError, match="motion"):
        make_rig(f_px=100.0, motion="wobble")
