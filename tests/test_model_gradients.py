"""Whole-problem Jacobians of TurntableModel by central differences (mrcal test-gradients style), and
the gauge freedoms counted from the rank of the Jacobian."""

import itertools

import numpy as np
import pytest

from reconstruct.geometry.model import TurntableModel, dense_jacobian, look_at, plus_active, recommended_masks
from reconstruct.geometry.problem import block_slices
from reconstruct.geometry.rotations import quat_from_matrix, quat_from_rotvec, quat_multiply

MODES = [("turntable", "p1"), ("turntable", "p2"), ("rigid", "p1"), ("rigid", "p2"),
         ("projective", "p2")]


def make_scene(motion, projection, n_points=6, n_frames=4, distortion=False, seed=0,
               general_whitening=True):
    """A small seeded scene: points in a unit cube, camera 45 deg above the table 5 units away,
    every point seen in every frame; observations are the exact projections."""
    rng = np.random.default_rng(seed)
    ipoint, iframe = (a.ravel() for a in np.meshgrid(np.arange(n_points), np.arange(n_frames),
                                                     indexing="ij"))
    n = ipoint.size
    if general_whitening:  # non-isotropic W exercises the (N, 2, 2) whitening path
        sqrt_info = np.eye(2) * 2.0 + 0.3 * rng.normal(size=(n, 2, 2))
    else:
        sqrt_info = np.tile(np.eye(2) / 0.5, (n, 1, 1))
    model = TurntableModel(ipoint, iframe, np.zeros((n, 2)), motion=motion, projection=projection,
                           sqrt_info=sqrt_info)
    R_cam_table, t_cam_table = look_at([0.0, -3.5, 3.5])
    values = dict(xyz=rng.uniform(-1, 1, size=(n_points, 3)), q_cam_table=quat_from_matrix(R_cam_table),
                  c=[0.1, -0.2, 0.3], pp=[320.0, 240.0], k=[-0.2, 0.05] if distortion else [0.0, 0.0])
    if projection == "p1":
        values.update(t=t_cam_table, f=600.0)
    else:
        values.update(t_xy=t_cam_table[:2], s=600.0 / t_cam_table[2], eta=1.0 / t_cam_table[2])
    theta = np.radians(25.0 * np.arange(n_frames)) + 0.1
    if motion == "turntable":
        values["theta"] = theta
    elif motion == "rigid":
        wobble = quat_from_rotvec(0.05 * rng.normal(size=(n_frames, 3)))
        values["q_j"] = quat_multiply(wobble, quat_from_rotvec(np.outer(theta, [0.0, 0.0, 1.0])))
        values["t_j"] = 0.2 * rng.normal(size=(n_frames, 3))
    else:  # eq. 7 with identity globals; small structure keeps 1 + z > 0
        values.update(q_cam_table=[1.0, 0, 0, 0], c=[0.0, 0, 0], t_xy=[0.0, 0], s=1.0, eta=1.0,
                      pp=[0.0, 0.0], xyz=0.3 * values["xyz"])
        values["M_j"] = np.eye(3) + 0.2 * rng.normal(size=(n_frames, 3, 3))
        values["t_xy_j"] = 0.1 * rng.normal(size=(n_frames, 2))
    params = model.initial_params(**values)
    model.uv = model.project(params) + rng.normal(size=(n, 2))  # residuals away from zero
    return model, params


# -- Jacobians -----------------------------------------------------------------------------------------

# Step and tolerance: residuals are O(1..1000) whitened pixels; central differences with H = 1e-6
# carry rounding ~eps |r| / H ~ 1e-7 and truncation ~H^2 |r'''|, so 1e-6 of the largest derivative
# separates correct from wrong (a wrong term is O(1) relative).
H = 1e-6
FD_RTOL = 1e-6


def active_groups(model):
    """Named groups of parameters that can be switched on and off independently."""
    groups = {"points": ("point", None), "frames": ("frame", None)}
    for b in model.global_blocks:
        groups[b.name] = ("global", b.name)
    return groups


def set_active(model, names):
    model.point_active[:] = "points" in names
    model.frame_active[:] = "frames" in names
    sl = block_slices(model.global_blocks)
    model.global_active[:] = False
    for b in model.global_blocks:
        if b.name in names:
            model.global_active[sl[b.name]] = True


def numeric_jacobian(model, params, n_active):
    cols = []
    for i in range(n_active):
        e = np.zeros(n_active)
        e[i] = H
        plus = model.evaluate(plus_active(model, params, e), jacobians=False).residuals
        minus = model.evaluate(plus_active(model, params, -e), jacobians=False).residuals
        cols.append(((plus - minus) / (2 * H)).ravel())
    return np.stack(cols, axis=1)


def column_groups(model):
    """The group name of every tangent column of :func:`dense_jacobian` with all parameters active
    (points, then frames, then globals; a quaternion counts 3)."""
    labels = ["points"] * (3 * model.n_points)
    frame_tangent = sum(b.tangent_size for b in model.frame_blocks)
    labels += ["frames"] * (frame_tangent * model.n_frames)
    for b in model.global_blocks:
        labels += [b.name] * b.tangent_size
    return np.array(labels)


@pytest.mark.parametrize("distortion", [False, True])
@pytest.mark.parametrize("motion,projection", MODES)
def test_every_combination_of_active_groups_selects_the_right_columns(motion, projection, distortion):
    # central differences once with everything active, then all 2^8 on/off combinations of the
    # groups must give exactly the matching columns of that checked Jacobian
    model, params = make_scene(motion, projection, n_points=3, n_frames=2, distortion=distortion)
    names = list(active_groups(model))
    set_active(model, names)
    full = dense_jacobian(model, params)
    numeric = numeric_jacobian(model, params, full.shape[1])
    np.testing.assert_allclose(full, numeric, atol=FD_RTOL * np.abs(numeric).max())
    groups = column_groups(model)
    for on in itertools.product([False, True], repeat=len(names)):
        chosen = [n for n, o in zip(names, on) if o]
        if not chosen:
            continue
        set_active(model, chosen)
        np.testing.assert_array_equal(dense_jacobian(model, params), full[:, np.isin(groups, chosen)],
                                      err_msg=f"active: {chosen}")


@pytest.mark.parametrize("motion,projection", MODES)
def test_ambient_blocks_central_difference(motion, projection):
    # the raw blocks, perturbing every ambient coordinate (quaternions off the unit sphere too)
    model, params = make_scene(motion, projection, n_points=3, n_frames=2, distortion=True,
                               general_whitening=False)
    ev = model.evaluate(params)
    for attr, J in (("points", ev.J_point), ("frames", ev.J_frame), ("globals_", ev.J_global)):
        arr = getattr(params, attr)
        flat = arr.reshape(-1)
        rows = np.arange(flat.size) // (arr.shape[-1])
        for i in range(flat.size):
            p_plus, p_minus = params.copy(), params.copy()
            getattr(p_plus, attr).reshape(-1)[i] += H
            getattr(p_minus, attr).reshape(-1)[i] -= H
            numeric = (model.evaluate(p_plus, False).residuals
                       - model.evaluate(p_minus, False).residuals) / (2 * H)
            col = i % arr.shape[-1]
            if attr == "globals_":
                analytic = J[:, :, col]
            else:
                index = model.ipoint if attr == "points" else model.iframe
                analytic = np.where((index == rows[i])[:, None], J[:, :, col], 0.0)
            scale = max(np.abs(numeric).max(), 1.0)
            np.testing.assert_allclose(analytic, numeric, atol=FD_RTOL * scale,
                                       err_msg=f"{attr} component {i}")


# -- gauge ---------------------------------------------------------------------------------------------

# Relative singular-value threshold for "zero": the true gauge directions give ~1e-16 relative
# (rounding), the weakest genuine direction in these scenes ~1e-6 (pixels per unit of pp vs. of
# points), so 1e-10 sits well between them.
RANK_RTOL = 1e-10


def nullity(model, params):
    J = dense_jacobian(model, params)
    sv = np.linalg.svd(J, compute_uv=False)
    return J.shape[1] - int(np.sum(sv > RANK_RTOL * sv[0]))


def free_masks(model, scenario):
    """The parameters a scenario estimates, before any gauge fixing (docs/formulation.md)."""
    sl = block_slices(model.global_blocks)
    translation = "t" if model.projection == "p1" else "t_xy"
    intrinsics = ["f"] if model.projection == "p1" else ["s", "eta"]
    names = {"projective": {"calibration": [], "sfm_known_camera": [], "sfm": []},
             "rigid": {"calibration": ["q_cam_table", "c", translation, *intrinsics, "pp"],
                       "sfm_known_camera": ["c"], "sfm": ["c"]},
             "turntable": {"calibration": ["q_cam_table", "c", translation, *intrinsics, "pp"],
                           "sfm_known_camera": ["c"],
                           "sfm": ["q_cam_table", "c", translation, *intrinsics]}}[model.motion][scenario]
    glob = np.zeros(model.global_dim, bool)
    for name in names:
        glob[sl[name]] = True
    points = np.full((model.n_points, 3), scenario != "calibration")
    return points, np.ones((model.n_frames, model.frame_dim), bool), glob


# (motion, projection, scenario, n_frames, gauge dof) -- the counts documented in docs/formulation.md
GAUGE_CASES = [
    ("turntable", "p1", "calibration", 1, 4),     # c (3) with t; theta_0 with q_cam_table
    ("turntable", "p1", "calibration", 5, 2),     # c_z with t; theta offset with q_cam_table
    ("turntable", "p2", "calibration", 5, 2),
    ("turntable", "p1", "sfm_known_camera", 5, 4),  # c (3) with the points; theta offset
    ("turntable", "p2", "sfm_known_camera", 5, 4),
    ("turntable", "p1", "sfm", 5, 7),             # + turn about, shift along the axis, scale
    ("turntable", "p2", "sfm", 5, 7),
    ("rigid", "p1", "calibration", 1, 9),         # q_cam_table, c, t absorbed by the frame poses
    ("rigid", "p1", "calibration", 5, 9),
    ("rigid", "p2", "calibration", 5, 9),         # q, c, t_xy (8) + t_j along the axis with s, eta
    ("rigid", "p1", "sfm_known_camera", 5, 10),   # c (3) + similarity (7)
    ("rigid", "p2", "sfm", 5, 10),
    ("projective", "p2", "calibration", 5, 0),
    ("projective", "p2", "sfm", 5, 15),           # projective transform of space
]


@pytest.mark.parametrize("motion,projection,scenario,n_frames,dof", GAUGE_CASES)
def test_gauge_freedoms_and_their_fixing(motion, projection, scenario, n_frames, dof):
    model, params = make_scene(motion, projection, n_points=8, n_frames=n_frames, seed=3)
    free = free_masks(model, scenario)
    model.point_active, model.frame_active, model.global_active = free
    n_free = dense_jacobian(model, params).shape[1]
    assert nullity(model, params) == dof
    fixed = recommended_masks(model, scenario, params)
    for f, r in zip(free, fixed):
        assert not np.any(r & ~f), "the recommended masks only switch parameters off"
    model.point_active, model.frame_active, model.global_active = fixed
    assert nullity(model, params) == 0
    # in tangent coordinates: exactly the gauge is fixed, nothing observable
    assert n_free - dense_jacobian(model, params).shape[1] == dof


@pytest.mark.parametrize("projection", ["p1", "p2"])
def test_turntable_sfm_with_a_free_principal_point_has_one_more_freedom(projection):
    # why "sfm" keeps pp known (docs/formulation.md): single-axis motion cannot separate pp, f, tilt
    model, params = make_scene("turntable", projection, n_points=8, n_frames=5, seed=3)
    points, frames, glob = free_masks(model, "sfm")
    glob[block_slices(model.global_blocks)["pp"]] = True
    model.point_active, model.frame_active, model.global_active = points, frames, glob
    assert nullity(model, params) == 7 + 1


@pytest.mark.parametrize("projection", ["p1", "p2"])
def test_turntable_calibration_of_a_flat_target_keeps_the_principal_point_known(projection):
    # a grid lying on the table is seen in one plane in every frame (one homography's constraints):
    # with pp free there are exact freedoms beyond the two gauges; the recommended masks fix pp
    model, params = make_scene("turntable", projection, n_points=8, n_frames=5, seed=3)
    params.points[:, 2] = 0.0
    model.point_active, model.frame_active, model.global_active = free_masks(model, "calibration")
    assert nullity(model, params) > 2
    fixed = recommended_masks(model, "calibration", params)
    assert not fixed[2][block_slices(model.global_blocks)["pp"]].any()
    model.point_active, model.frame_active, model.global_active = fixed
    assert nullity(model, params) == 0
