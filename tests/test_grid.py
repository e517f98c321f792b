"""calib.grid: labelling rendered grids, orientation rules, tracking over a full turn."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from calib.detect import apply_homography, detect_dots
from calib.grid import (GridLabels, associate, label_grid, local_spacing_px, off_homography, rigid_2d,
                        track_grid, track_images)
from calib.target import DotGrid
from helpers_detect import camera_homography, grid_view, render_coverage, rot_x, rot_z, shade

SIZE_HW = (360, 480)


def truth_permutation(labels: GridLabels, truth_uv, tol_px):
    """``perm[i]`` = the true dot that label ``i`` sits on (-1 if none within ``tol_px``)."""
    d, j = cKDTree(truth_uv).query(np.nan_to_num(labels.uv, nan=-1e9))
    return np.where(d <= tol_px, j, -1)


def rotation_of(perm, target: DotGrid):
    """The k (in quarter turns) with truth point perm[i] = Rz(k 90 deg) label point i, or None."""
    xy = target.points_in_obj()[:, :2]
    for k in range(4):
        if np.allclose(xy[perm] , xy @ rot_z(k * np.pi / 2)[:2, :2].T, atol=1e-9):
            return k
    return None


def x_axis_direction(H, target):
    o, x = apply_homography(H, [[0.0, 0.0], [target.pitch_mm, 0.0]])
    return (x - o) / np.linalg.norm(x - o)


@pytest.mark.parametrize("seed", range(4))
def test_rendered_grid_is_labelled_under_rotation_tilt_blur_noise_gradient(seed):
    rng = np.random.default_rng(seed)
    target = DotGrid(7, 7, 19.0, 9.5) if seed % 2 == 0 else DotGrid(8, 10, 25.0, 15.0)
    psi = rng.uniform(0, 360)
    H = grid_view(target.rows, target.cols, target.pitch_mm, psi_deg=psi,
                  tilt_deg=rng.uniform(0, 50), size_hw=SIZE_HW, fill=0.75)
    xy = target.points_in_obj()[:, :2]
    cov = render_coverage(H, xy, target.dot_radius_mm, SIZE_HW, supersample=8)
    img = shade(cov, gradient=rng.uniform(-0.4, 0.4, 2), blur_px=rng.uniform(0.5, 1.2),
                noise=rng.uniform(1, 4), seed=seed)
    dots = detect_dots(img, radius_range_px=(2.0, 20.0))
    labels = label_grid(dots.centres_uv, target, areas_px=dots.areas_px)
    assert labels.status == "found" and labels.n_labelled == target.n_dots
    # 0.5 px: centres are within ~0.1 px of H(c) (noise, bias); a wrong label is a pitch away
    perm = truth_permutation(labels, apply_homography(H, xy), tol_px=0.5)
    # every label on a distinct true dot, related to the truth by a rotation of the grid only
    assert np.all(perm >= 0) and len(set(perm)) == target.n_dots
    assert rotation_of(perm, target) is not None
    if target.rows != target.cols:  # a rectangular grid only has the half-turn symmetry
        assert rotation_of(perm, target) in (0, 2)
    # first-frame rule: +x points within 45 degrees of image right (+u)
    assert x_axis_direction(labels.H_img_obj, target)[0] >= np.cos(np.radians(45)) - 1e-9
    # z towards the camera: the image of (x, y) is left-handed in (u, v) with v down
    o, x, y = apply_homography(labels.H_img_obj, [[0, 0], [1, 0], [0, 1]])
    ex, ey = x - o, y - o
    assert ex[0] * ey[1] - ex[1] * ey[0] < 0


def synthetic_view(target, psi_deg, tilt_deg=30.0, noise=0.0, seed=0):
    H = grid_view(target.rows, target.cols, target.pitch_mm, psi_deg=psi_deg, tilt_deg=tilt_deg)
    uv = apply_homography(H, target.points_in_obj()[:, :2])
    return uv + np.random.default_rng(seed).normal(0, noise, uv.shape), H


def test_clutter_and_a_missing_dot():
    target = DotGrid(7, 7, 19.0, 9.5)
    uv, H = synthetic_view(target, 17.0, noise=0.1)
    rng = np.random.default_rng(1)
    clutter = rng.uniform([0, 0], [640, 480], (25, 2))
    # clutter far from the grid, plus one fake dot exactly one pitch beyond the last column
    far = np.linalg.norm(clutter[:, None] - uv[None], axis=2).min(axis=1) > 20
    beyond = apply_homography(H, [[4 * 19.0, 0.0]])
    keep = np.ones(target.n_dots, bool)
    keep[target.index(2, 4)] = False
    centres = np.r_[uv[keep], clutter[far], beyond]
    labels = label_grid(centres, target)
    assert labels.status == "found" and labels.n_labelled == target.n_dots - 1
    perm = truth_permutation(labels, uv, tol_px=0.5)  # 0.1 px noise: 5 sigma; pitch ~50 px
    missing = np.flatnonzero(np.isnan(labels.uv[:, 0]))
    assert len(missing) == 1 and np.all(perm[np.isfinite(labels.uv[:, 0])] >= 0)
    assert rotation_of(np.where(perm >= 0, perm, target.index(2, 4)), target) is not None


def test_partly_visible_grid_is_not_labelled():
    target = DotGrid(7, 7, 19.0, 9.5)
    uv, _ = synthetic_view(target, 0.0, tilt_deg=0.0)
    cut = target.rows_cols()[:, 1] < 6  # the last column is outside the image
    labels = label_grid(uv[cut], target, min_fraction=0.5)
    assert not labels.found and labels.status.startswith("not found")
    assert np.all(np.isnan(labels.uv)) and np.all(labels.detection_index == -1)


def test_too_few_and_bad_input():
    target = DotGrid(7, 7, 19.0, 9.5)
    assert label_grid(np.zeros((3, 2)), target).status.startswith("not found: 3 detections")
    with pytest.raises(ValueError, match=r"\(M, 2\)"):
        label_grid(np.zeros((10, 3)), target)
    with pytest.raises(ValueError, match="NaN"):
        label_grid(np.full((60, 2), np.nan), target)
    with pytest.raises(ValueError, match="areas_px"):
        label_grid(np.zeros((60, 2)), target, areas_px=np.ones(5))
    with pytest.raises(ValueError, match="reference_uv"):
        label_grid(np.zeros((60, 2)), target, reference_uv=np.zeros((3, 2)))


def turntable_h(target, theta_deg, tilt_deg=135.0, f_px=700.0, dist_mm=600.0,
                c_mm=(12.0, -7.0), size_hw=(480, 640)):
    """Grid lying on a turntable (object z = table z, up), turned by theta about the table axis
    which passes through object point c; camera tilt as in docs/conventions.md (135 = 45 down)."""
    R_cam_table = rot_x(np.radians(tilt_deg))
    R_cam_obj = R_cam_table @ rot_z(np.radians(theta_deg))
    c = np.r_[c_mm, 0.0]
    t = np.array([0.0, 0.0, dist_mm]) - R_cam_obj @ c
    h, w = size_hw
    return camera_homography(f_px, ((w - 1) / 2, (h - 1) / 2), R_cam_obj, t)


@pytest.mark.parametrize("step_deg", [5.0, 20.0])
def test_tracking_over_a_full_turn_keeps_labels_continuous(step_deg):
    """360 degrees of turntable motion with noise, dropped dots and clutter: every frame is labelled
    and every label stays on the same physical dot (the one frame 0 gave it)."""
    target = DotGrid(7, 7, 19.0, 9.5)
    rng = np.random.default_rng(7)
    xy = target.points_in_obj()[:, :2]
    thetas = np.arange(0.0, 360.0 + step_deg, step_deg)
    frames, truths, kept = [], [], []
    for theta in thetas:
        truth = apply_homography(turntable_h(target, theta), xy)
        keep = (rng.random(target.n_dots) > 0.05) | (theta == 0)  # frame 0 complete: the reference
        clutter = rng.uniform([0, 0], [640, 480], (5, 2))
        clutter = clutter[np.linalg.norm(clutter[:, None] - truth[None], axis=2).min(axis=1) > 15]
        frames.append(np.r_[truth[keep] + rng.normal(0, 0.2, (keep.sum(), 2)), clutter])
        truths.append(truth)
        kept.append(keep)
    results = track_grid(frames, target, turntable=True)  # and no frame rejected as foreign
    assert all(r.found for r in results)
    assert results[0].status == "found"
    assert all(r.status == "tracked" for r in results[3:])  # once the motion is known
    perm0 = truth_permutation(results[0], truths[0], tol_px=1.0)  # 0.2 px noise: 5 sigma
    for r, truth, keep in zip(results, truths, kept):
        perm = truth_permutation(r, truth, tol_px=1.0)
        labelled = np.isfinite(r.uv[:, 0])
        np.testing.assert_array_equal(perm[labelled], perm0[labelled])
        assert labelled.sum() == keep.sum()  # every dot that was there, and nothing else


def test_tracking_skips_a_lost_frame():
    target = DotGrid(7, 7, 19.0, 9.5)
    xy = target.points_in_obj()[:, :2]
    truths = [apply_homography(turntable_h(target, th), xy) for th in np.arange(0, 100, 10.0)]
    frames = list(truths)
    frames[4] = np.zeros((0, 2))  # e.g. an occluded frame
    results = track_grid(frames, target)
    assert results[4].status.startswith("not found")
    perm0 = truth_permutation(results[0], truths[0], tol_px=0.01)  # noise-free: exact positions
    for j in (5, 6, 9):
        assert results[j].found
        np.testing.assert_array_equal(truth_permutation(results[j], truths[j], 0.01), perm0)


@pytest.mark.parametrize("other_tilt_deg, other_dist_mm", [(120.0, 600.0), (150.0, 600.0),
                                                          (135.0, 700.0)])
def test_a_frame_of_another_sequence_is_rejected_on_a_turntable(other_tilt_deg, other_dist_mm):
    """Frame 4 is the grid seen from another tilt or distance: rejected as no turntable turn, and
    the frames after it keep their labels (tracked from frame 3, not from the foreign frame)."""
    target = DotGrid(7, 7, 19.0, 9.5)
    rng = np.random.default_rng(3)
    xy = target.points_in_obj()[:, :2]
    truths = [apply_homography(turntable_h(target, th), xy) for th in np.arange(0.0, 80.0, 10.0)]
    truths[4] = apply_homography(turntable_h(target, 55.0, tilt_deg=other_tilt_deg,
                                             dist_mm=other_dist_mm), xy)
    frames = [t + rng.normal(0.0, 0.2, t.shape) for t in truths]
    results = track_grid(frames, target, turntable=True)
    assert results[4].status.startswith("rejected: no turntable turn of frame 3"), results[4].status
    assert not results[4].found
    perm0 = truth_permutation(results[0], truths[0], tol_px=1.0)  # 0.2 px noise: 5 sigma
    for j in (1, 2, 3, 5, 6, 7):
        assert results[j].found, (j, results[j].status)
        np.testing.assert_array_equal(truth_permutation(results[j], truths[j], 1.0), perm0)
    # without the turntable check the foreign frame is taken: the check is what rejects it
    assert track_grid(frames, target)[4].found


@pytest.mark.parametrize("tilt_deg, noise_px", [(135.0, 0.3), (100.0, 2.0)])
def test_off_homography_flags_wrong_dots_and_keeps_noisy_right_ones(tilt_deg, noise_px):
    """Labels 0.4 spacings or more off are flagged; right dots are not, even when a grazing view
    (10 degrees above the table) makes the spacing along the view a few noise levels."""
    target = DotGrid(7, 7, 19.0, 9.5)
    rng = np.random.default_rng(5)
    H = turntable_h(target, 30.0, tilt_deg=tilt_deg)
    xy = target.points_in_obj()[:, :2]
    uv = apply_homography(H, xy) + rng.normal(0.0, noise_px, (target.n_dots, 2))
    spacing = np.min(local_spacing_px(H, target))
    # the grazing case: a quarter spacing is about one noise sigma, so the spacing rule alone would
    # drop about 60 % of the right dots (exp(-1/2)); the 5-sigma rule keeps them
    assert 0.25 * spacing < 1.2 * noise_px or tilt_deg == 135.0
    assert not off_homography(uv, target).any()
    wrong, missing = np.split(rng.choice(target.n_dots, 6, replace=False), [5])
    uv[wrong] += [[40.0, -25.0], [0.0, 60.0], [-80.0, 0.0], [30.0, 30.0], [-50.0, 70.0]]
    uv[missing] = np.nan  # a missing dot is neither flagged nor in the way
    flagged = off_homography(uv, target)
    np.testing.assert_array_equal(np.flatnonzero(flagged), np.sort(wrong))
    with pytest.raises(ValueError, match="shape"):
        off_homography(uv[:10], target)


def test_rigid_2d_recovers_a_turn_and_shift_and_never_a_reflection():
    rng = np.random.default_rng(0)
    src = rng.normal(0.0, 10.0, (20, 2))
    a = np.radians(130.0)
    R_true = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    R, t = rigid_2d(src, src @ R_true.T + [3.0, -4.0])
    np.testing.assert_allclose(R, R_true, atol=1e-12)  # exact data: rounding only
    np.testing.assert_allclose(t, [3.0, -4.0], atol=1e-12)
    R_mirror, _ = rigid_2d(src, src * [1.0, -1.0])  # a reflection: the best proper rotation
    assert np.linalg.det(R_mirror) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="shape"):
        rigid_2d(src, src[:5])


def test_associate_refuses_a_dot_claimed_twice():
    target = DotGrid(3, 3, 10.0, 4.0)
    truth = target.points_in_obj()[:, :2] * 5 + 100
    centres = truth[:8]  # dot 8 is missing and wrongly predicted next to dot 7
    pred = truth.copy()
    pred[8] = truth[7] + [5.0, 0.0]
    result = associate(centres, pred, np.full(9, 20.0), target, min_fraction=0.5)
    assert result.found and result.detection_index[8] == -1 and result.detection_index[7] == -1


def test_track_images_over_a_rendered_turn():
    target = DotGrid(5, 5, 19.0, 9.5)
    xy = target.points_in_obj()[:, :2]
    size_hw = (240, 320)
    thetas = np.arange(0.0, 361.0, 30.0)
    images, truths = [], []
    for j, theta in enumerate(thetas):
        H = turntable_h(target, theta, f_px=500.0, dist_mm=450.0, size_hw=size_hw)
        cov = render_coverage(H, xy, target.dot_radius_mm, size_hw, supersample=8)
        images.append(shade(cov, blur_px=0.8, noise=2.0, seed=j))
        truths.append(apply_homography(H, xy))
    images[5] = None  # a missing frame
    results, dots = track_images(images, target, radius_range_px=(2.0, 15.0))
    assert results[5].status == "not found: no image" and dots[5] is None
    del results[5], truths[5]
    assert all(r.found and r.n_labelled == target.n_dots for r in results)
    # rendered dots: centres within ~0.1 px of H(c) (bias, noise); neighbours are ~15 px away
    perm0 = truth_permutation(results[0], truths[0], tol_px=0.5)
    assert np.all(perm0 >= 0)
    for r, truth in zip(results, truths):
        np.testing.assert_array_equal(truth_permutation(r, truth, tol_px=0.5), perm0)


@pytest.mark.parametrize("rows, cols, psi_deg", [(7, 7, 0.0), (7, 7, 30.0), (7, 7, 45.0),
                                                  (7, 7, 70.0), (8, 10, 30.0), (8, 10, 45.0)])
def test_oblique_view_is_labelled_not_sheared(rows, cols, psi_deg):
    """27.9 degrees above the table, as in the paper: the spacing along one image axis is under
    half the other, so neighbour-based lattice vectors can come out sheared. The labelling must be
    the true one up to a rotation of the grid, never a sheared lattice (on a rendered 8x10 view
    61 degrees from frontal a sheared window once held 64 of the 80 dots, above min_fraction)."""
    target = DotGrid(rows, cols, 19.0, 9.5)
    uv, _ = synthetic_view(target, psi_deg, tilt_deg=62.1, noise=0.05, seed=3)
    labels = label_grid(uv, target)
    assert labels.found and labels.n_labelled == target.n_dots
    perm = truth_permutation(labels, uv, tol_px=0.01)  # the labelled uv are the given points
    assert rotation_of(perm, target) is not None


def test_grid_bigger_than_the_target_is_refused():
    """A 9x9 lattice searched as a 7x7 grid: any 7x7 window leaves real dots on the lattice ring
    just outside it, so no labelling is returned (the same check refuses sheared labellings of
    oblique views, see the test above, which failed without it)."""
    big = DotGrid(9, 9, 19.0, 9.5)
    uv, _ = synthetic_view(big, 20.0, tilt_deg=20.0)
    labels = label_grid(uv, DotGrid(7, 7, 19.0, 9.5))
    assert not labels.found and "refused" in labels.status
    # the same detections are found as the 9x9 grid they are
    assert label_grid(uv, big).n_labelled == 81
