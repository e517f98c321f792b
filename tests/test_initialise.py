"""Factorisation starts for the LM engine (reconstruct.scan.initialise) against simulated ground truth."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from helpers_bench import robustness
from reconstruct.geometry.align import align_similarity
from reconstruct.scan.initialise import (INCOMPLETE, METHODS, factorise, observation_grid,
                                    initial_params, problem_inputs, relative_to_params,
                                    triangulate_points, triangulate_segments, turntable_angles)
from reconstruct.scan.inputs import build_model, segment_problem_inputs
from reconstruct.scan.lines import LineSfmOptions, reconstruct_segments
from reconstruct.geometry.rotations import rz
from reconstruct.geometry.rig import Camera
from reconstruct.scan.stages import compact
from reconstruct.features.tracks import Segments, Tracks
from turntable_sim.presets import simulate



def truth_camera(T):
    K = np.asarray(T["K"])
    return Camera(K[0, 0], (K[0, 2], K[1, 2]), tuple(T["q_cam_table"]), tuple(T["t"]))


def sphere_case(**overrides):
    """Tracks, camera and true points (in track order) of the paper's sphere test."""
    sim = simulate("object", "szeliski93-sphere", tracks_only=True, **overrides)
    t = sim.tracks
    tracks = Tracks(t[:, 0].astype(np.int64), t[:, 1].astype(np.int64), t[:, 2:4])
    return tracks, truth_camera(sim.truth), np.asarray(sim.truth["points"])


def cube_case(**overrides):
    """Segments, camera and true endpoints ``(2 S, 3)`` (endpoint ``uv1`` then ``uv2``) of the
    paper's cube test."""
    sim = simulate("lines", "szeliski93-cube-lines", tracks_only=True, **overrides)
    s = sim.segments
    segs = Segments(s[:, 0].astype(np.int64), s[:, 1].astype(np.int64), s[:, 2:4], s[:, 4:6])
    T = sim.truth
    return segs, truth_camera(T), np.asarray(T["points"])[np.asarray(T["segments"])].reshape(-1, 3)


def perspective_case(seed=0, n_frames=8, n_points=30, n_lines=12):
    """Oliensis-Werman's own regime as tracks and segments: a 0.6 rad field of view, depths 8-12,
    camera centres within +-1.2 in every direction, rotations of ~5 deg (tests of
    reconstruct.scan.factorization); the camera at the table origin's frame, f = 1000 px."""
    rng = np.random.default_rng(seed)
    f, pp = 1000.0, np.array([320.0, 240.0])
    camera = Camera(f, tuple(pp), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 10.0))

    def sample(k):
        z = rng.uniform(8, 12, k)
        return np.stack([rng.uniform(-0.3, 0.3, k) * z, rng.uniform(-0.3, 0.3, k) * z, z], -1)

    x_cam0 = sample(n_points)
    ends_cam0 = np.stack([sample(n_lines), sample(n_lines)], axis=1)
    C = np.vstack([np.zeros(3), rng.uniform(-1.2, 1.2, (n_frames - 1, 3))])
    R = Rotation.from_rotvec(np.vstack([np.zeros(3), np.radians(5.0) * rng.normal(
        size=(n_frames - 1, 3)) / np.sqrt(3)])).as_matrix()

    def pixels(x):
        p = np.einsum("fij,fpj->fpi", R, x[None] - C[:, None])
        return f * p[..., :2] / p[..., 2:] + pp

    uv, e1, e2 = pixels(x_cam0), pixels(ends_cam0[:, 0]), pixels(ends_cam0[:, 1])
    F, P, S = n_frames, n_points, n_lines
    tracks = Tracks(np.repeat(np.arange(F), P), np.tile(np.arange(P), F), uv.reshape(-1, 2))
    segs = Segments(np.repeat(np.arange(F), S), np.tile(np.arange(S), F), e1.reshape(-1, 2),
                    e2.reshape(-1, 2))
    # object frame = table frame = camera 0's frame shifted by t_cam_table
    return tracks, segs, camera, x_cam0 - [0, 0, 10.0], ends_cam0.reshape(-1, 3) - [0, 0, 10.0]


def solve_from(features, camera, motion, start, sigma_px=1.0):
    """The known-camera LM from ``start`` (no depth check: the start decides the branch)."""
    inputs = segment_inputs(features, sigma_px)
    return reconstruct_segments(inputs, camera, LineSfmOptions(
        "turntable" if motion == "turntable" else "free", depth_check=False, reject_sigma=None,
        max_iterations=100), start=start)


def segment_inputs(features, sigma_px=1.0):
    if isinstance(features, Tracks):
        return segment_problem_inputs(tracks=features, sigma_px=sigma_px)
    return segment_problem_inputs(segments=features, sigma_px=sigma_px)


def model_for(features, motion, sigma_px=1.0):
    return build_model(segment_inputs(features, sigma_px), motion, "p2")


# -- building blocks ------------------------------------------------------------------------------------

def random_poses(rng, n):
    """Cameras 8-12 away from the origin looking roughly at it: ``p_in_cam = R p + t``."""
    R = Rotation.from_rotvec(0.3 * rng.normal(size=(n, 3))).as_matrix()
    t = np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(8, 12, n)])
    return R, t


def project(K, R, t, X):
    x = np.einsum("fab,pb->fpa", R, X) + t[:, None]
    return x[..., :2] / x[..., 2:] * K[0, 0] + K[:2, 2]


def test_triangulate_points_is_exact_on_exact_data():
    rng = np.random.default_rng(0)
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    R, t = random_poses(rng, 5)
    X = rng.uniform(-2, 2, (20, 3))
    # double-precision round-off of a 4x(2F) SVD on coordinates of size ~10
    np.testing.assert_allclose(triangulate_points(project(K, R, t, X), R, t, K), X, atol=1e-9)


def test_triangulate_segments_finds_frame_0_endpoints_despite_slides():
    rng = np.random.default_rng(1)
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    R, t = random_poses(rng, 5)
    a, b = rng.uniform(-2, 2, (7, 3)), rng.uniform(-2, 2, (7, 3))
    # every frame sees its own piece of the line; frame 0 sees exactly a..b
    s = np.vstack([[0.0, 1.0], rng.uniform(-0.3, 1.3, (4, 2))])
    ends = a[None, :, None] + s[:, None, :, None] * (b - a)[None, :, None]      # (F, S, 2, 3)
    px = np.stack([np.stack([project(K, R[f:f + 1], t[f:f + 1], ends[f, :, k])[0] for k in (0, 1)], 1)
                   for f in range(5)])
    got = triangulate_segments(px, R, t, K)
    # round-off of the plane SVD: 1e-9 of coordinates of size ~2
    np.testing.assert_allclose(got, np.stack([a, b], 1), atol=1e-9)


def test_turntable_angles_of_rz_and_of_a_perturbed_rz():
    theta = np.radians([0.0, 1.0, -30.0, 170.0])
    np.testing.assert_allclose(turntable_angles(rz(theta)), theta, atol=1e-15)   # round-off
    tilt = Rotation.from_rotvec([0.01, 0.0, 0.0]).as_matrix()
    # a tilt about x leaves the best angle about z unchanged (the Rz fit is a 2x2 Procrustes)
    np.testing.assert_allclose(turntable_angles(rz(theta) @ tilt), theta, atol=1e-12)


def test_numbering_equals_sfm_compact():
    tracks, _, _ = sphere_case(seed=0, dropout=0.2)
    inputs, data = problem_inputs(tracks), compact(tracks, 1.0)
    np.testing.assert_array_equal(inputs.ipoint, data.ipoint)
    np.testing.assert_array_equal(inputs.iframe, data.iframe)
    np.testing.assert_array_equal(inputs.track_ids, data.track_ids)


# -- zero noise: every initialiser leads LM to the exact structure ---------------------------------------

CASES = [
    ("plane", "sphere", "turntable"), ("plane", "sphere", "rigid"),
    ("tomasi-kanade", "sphere", "turntable"), ("tomasi-kanade", "sphere", "rigid"),
    ("quan-kanade", "cube", "turntable"), ("quan-kanade", "cube", "rigid"),
    ("oliensis", "perspective-points", "rigid"), ("oliensis", "perspective-lines", "rigid"),
]


def case(kind):
    if kind == "sphere":
        return sphere_case(seed=0, step_deg=4.0)
    if kind == "cube":
        return cube_case(seed=1)
    tracks, segs, camera, X, ends = perspective_case()
    return (tracks, camera, X) if kind == "perspective-points" else (segs, camera, ends)


@pytest.mark.parametrize("method,kind,motion", CASES)
def test_zero_noise_start_converges_to_the_exact_structure(method, kind, motion):
    features, camera, truth = case(kind)
    init = initial_params(method, features, camera, model_for(features, motion))
    assert init.usable, init.message
    res = solve_from(features, camera, motion, init.params)
    assert res.usable, res.message
    # the tracks carry 6 decimals (1e-6 px): 1e-4 of an object of size 100 (1e-3 of the
    # perspective scene of size ~5, whose scale is fixed by the known camera only in turntable mode)
    assert align_similarity(res.params.points, truth).rms < 1e-4
    assert res.history[-1]["rms_px"] < 1e-5       # 6-decimal tracks and the LM tolerances


def test_oliensis_refuses_the_turntable_sphere_it_cannot_solve():
    # turntable camera centres are coplanar and the view nearly orthographic: Oliensis-Werman's
    # structure comes out with points behind the cameras, so the start is refused rather than used
    features, camera, _ = case("sphere")
    init = initial_params("oliensis", features, camera, model_for(features, "turntable"))
    assert not init.usable
    assert "behind" in init.message


@pytest.mark.parametrize("method,kind,motion,bound", [
    ("tomasi-kanade", "sphere", "turntable", 0.5),
    ("quan-kanade", "cube", "turntable", 5.0),
    ("oliensis", "perspective-points", "rigid", 1e-6),
    ("oliensis", "perspective-lines", "rigid", 1e-6),
])
def test_zero_noise_start_is_close_to_the_truth(method, kind, motion, bound):
    """The starts themselves, where the factorisation's assumptions hold: Tomasi-Kanade's weak
    perspective on a sphere 90 px across is good to ~0.1 % of its size (bound 0.5 of 100), the
    line factorisation with its affine cameras to a few percent (bound 5 of a cube of side 100);
    Oliensis-Werman is exact on its own perspective regime (bound 1e-6 of a scene of size ~5:
    its iteration stops at 1e-12 relative change)."""
    features, camera, truth = case(kind)
    init = initial_params(method, features, camera, model_for(features, motion))
    assert init.usable, init.message
    assert align_similarity(init.params.points, truth).rms < bound


def test_mirror_candidate_with_the_lower_probe_cost_is_the_true_one():
    tracks, camera, truth = sphere_case(seed=3, step_deg=4.0)
    model = model_for(tracks, "turntable")
    init = initial_params("tomasi-kanade", tracks, camera, model)
    assert len(init.candidates) == 2 and init.probe_iterations > 0
    kept = [c for c in init.candidates if c.get("kept")]
    other = [c for c in init.candidates if not c.get("kept")]
    assert kept[0]["probe_cost"] < other[0]["probe_cost"]
    uv, _ = observation_grid(model)
    K = np.array([[camera.f_px, 0, camera.pp[0]], [0, camera.f_px, camera.pp[1]], [0, 0, 1]])
    _, _, _, candidates = factorise("tomasi-kanade", uv, len(truth), K)
    errors = {c.mirrored: align_similarity(relative_to_params(c, model, camera, uv, len(truth)).points,
                                           truth).rms for c in candidates}
    # the kept candidate is close (0.5 of a sphere of diameter 100), the other is a depth-reversed
    # structure with wrong angles (tens of units off)
    assert errors[kept[0]["mirrored"]] < 0.5 < 10 < errors[other[0]["mirrored"]]


def test_free_motion_start_has_its_poses_on_the_camera_of_frame_0():
    tracks, camera, truth = sphere_case(seed=0, step_deg=4.0)
    model = model_for(tracks, "rigid")
    init = initial_params("tomasi-kanade", tracks, camera, model)
    # frame 0 is the gauge of free motion: the identity pose (1e-12: round-off of R_ct^T (b - t_ct))
    np.testing.assert_allclose(init.params.frames[0], [1, 0, 0, 0, 0, 0, 0], atol=1e-12)
    # the median depth of the start in camera 0 is the object origin's (the free scale's choice)
    R, t = model.cam_from_object(init.params)
    depth = init.params.points @ R[0][2] + t[0, 2]
    assert abs(np.median(depth) - camera.t_cam_table[2]) < 1e-9 * camera.t_cam_table[2]   # round-off
    # unit quaternions (round-off of the matrix-to-quaternion conversion)
    np.testing.assert_allclose(np.linalg.norm(init.params.frames[:, :4], axis=1), 1.0, atol=1e-12)


# -- noise ---------------------------------------------------------------------------------------------

def test_noisy_tomasi_kanade_start_reaches_the_cramer_rao_bound():
    errors, sigmas = [], []
    for seed in range(3):
        tracks, camera, truth = sphere_case(seed=seed, step_deg=4.0, noise=0.5)
        init = initial_params("tomasi-kanade", tracks, camera, model_for(tracks, "turntable", 0.5))
        assert init.usable, init.message
        res = solve_from(tracks, camera, "turntable", init.params, sigma_px=0.5)
        assert res.usable, res.message
        errors.append(align_similarity(res.params.points, truth).rms)
        m = res.model
        n_active = int(m.point_active.sum() + m.frame_active.sum() + m.global_active.sum())
        r = m.project(res.params) - m.uv
        sigmas.append(np.sqrt(np.sum(r ** 2) / (r.size - n_active)))
    rms_error = np.sqrt(np.mean(np.square(errors)))
    crb = robustness.sphere_bound("turntable", 4.0, 0.5)      # 1.76: Fisher information at the truth
    # 3 draws of an RMS over 96 points scatter by ~+-40 %: the efficient estimate sits at the bound
    assert 0.6 * crb < rms_error < 1.5 * crb, (errors, crb)
    # residual std per coordinate equals the injected 0.5 px (4 % = ~3 sampling errors of 3x1200 dof)
    np.testing.assert_allclose(np.mean(sigmas), 0.5, rtol=0.04)


# -- what the factorisations cannot take -------------------------------------------------------------------

def drop(tracks, frame, track):
    keep = ~((tracks.frame == frame) & (tracks.track == track))
    return Tracks(tracks.frame[keep], tracks.track[keep], tracks.uv[keep])


def test_incomplete_tracks_give_oliensis_a_status_naming_them():
    tracks, camera, _ = sphere_case(seed=0, step_deg=4.0)
    tracks = drop(tracks, 3, 17)
    init = initial_params("oliensis", tracks, camera, model_for(tracks, "turntable"))
    assert init.status == INCOMPLETE and not init.usable and init.params is None
    assert "every frame" in init.message and "[17]" in init.message and "[3]" in init.message
    # the flat start has no such requirement
    assert initial_params("plane", tracks, camera, model_for(tracks, "turntable")).usable


# -- partial tracks: Tomasi-Kanade ---------------------------------------------------------------------

@pytest.mark.parametrize("motion", ["turntable", "rigid"])
@pytest.mark.parametrize("overrides", [
    dict(frames=8, step_deg=4.0, dropout=0.3),
    dict(frames=24, step_deg=5.0, visibility="normal"),
], ids=["dropout 30 %", "24 x 5 deg, points turning away"])
def test_partial_tracks_tomasi_kanade_start_converges_to_the_exact_structure(overrides, motion):
    tracks, camera, truth = sphere_case(seed=2, **overrides)
    model = model_for(tracks, motion)
    missing = observation_grid(model)[1]
    assert missing.mean() > 0.25        # 30.7 % dropped; 26.8 % turned away over 115 deg
    init = initial_params("tomasi-kanade", tracks, camera, model)
    assert init.usable and "missing points" in init.message, init.message
    # weak perspective on a perspective sphere ~90 px across: the start is within a few units of
    # a sphere of diameter 100 (measured 0.06 and 0.31 turntable, 1.6 and 1.3 free motion)
    ids = problem_inputs(tracks).track_ids
    assert align_similarity(init.params.points, truth[ids]).rms < 3
    res = solve_from(tracks, camera, motion, init.params)
    assert res.usable, res.message
    # as for complete tracks: 6-decimal tracks, 1e-4 of an object of size 100
    assert align_similarity(res.params.points, truth[ids]).rms < 1e-4


def test_partial_tracks_need_four_in_every_frame():
    tracks, camera, _ = sphere_case(seed=0, step_deg=4.0)
    keep = (tracks.frame != 5) | (tracks.track < 3)     # frame 5 sees tracks 0, 1, 2 only
    tracks = Tracks(tracks.frame[keep], tracks.track[keep], tracks.uv[keep])
    init = initial_params("tomasi-kanade", tracks, camera, model_for(tracks, "turntable"))
    assert init.status == INCOMPLETE and "4 tracks in every frame" in init.message
    assert "[5]" in init.message and "[3]" in init.message


def test_triangulate_points_skips_the_frames_that_miss_a_point():
    rng = np.random.default_rng(1)
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    R, t = random_poses(rng, 5)
    X = rng.uniform(-1, 1, (12, 3))
    uv = project(K, R, t, X)
    hidden = np.random.default_rng(2).uniform(size=(5, 12)) < 0.5
    hidden[:2, ::2] = False                     # every point in >= 2 frames
    hidden[-2:, 1::2] = False
    uv[hidden] = np.nan
    assert hidden.mean() > 0.2
    # exact data: round-off of a 4-column SVD (points ~1 at depth ~10)
    np.testing.assert_allclose(triangulate_points(uv, R, t, K), X, atol=1e-9)


def test_incomplete_segments_give_a_status_naming_them():
    segs, camera, _ = cube_case(seed=1)
    keep = ~((segs.frame == 5) & (segs.segment == 4))
    segs = Segments(segs.frame[keep], segs.segment[keep], segs.uv1[keep], segs.uv2[keep])
    init = initial_params("oliensis", segs, camera, model_for(segs, "turntable"))
    assert init.status == INCOMPLETE and "segments [4]" in init.message and "[5]" in init.message
    # Quan-Kanade takes them, but not a segment seen in 2 frames only
    keep = (segs.segment != 6) | (segs.frame < 2)
    segs = Segments(segs.frame[keep], segs.segment[keep], segs.uv1[keep], segs.uv2[keep])
    init = initial_params("quan-kanade", segs, camera, model_for(segs, "turntable"))
    assert init.status == INCOMPLETE and "in 3 frames" in init.message
    assert "segments [6]" in init.message and "[2]" in init.message


def test_partial_segments_quan_kanade_start_converges_to_the_exact_structure():
    # turntable motion (only the factorisation's rotations are used); in free motion on these
    # close views (28 deg) the start itself is 78 off and the LM from it ends 80 off
    # (docs/initialisers.md)
    motion = "turntable"
    segs, camera, truth = cube_case(seed=1, dropout=0.15)
    model = model_for(segs, motion)
    assert observation_grid(model)[1].mean() > 0.1         # 15 % of the segments dropped
    init = initial_params("quan-kanade", segs, camera, model)
    assert init.usable and "missing" in init.message, init.message
    res = solve_from(segs, camera, motion, init.params)
    assert res.usable, res.message
    # as for complete segments: 6-decimal segment files, 1e-4 of a cube of side 100
    assert align_similarity(res.params.points, truth).rms < 1e-4


def test_triangulate_segments_uses_the_frames_that_see_each_segment():
    rng = np.random.default_rng(3)
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    R, t = random_poses(rng, 5)
    ends = rng.uniform(-1, 1, (6, 2, 3))
    seg = np.stack([project(K, R, t, ends[:, 0]), project(K, R, t, ends[:, 1])], axis=2)
    seg[0, :3] = np.nan                         # segments 0-2 first seen in frame 1
    seg[2:4, 4] = np.nan
    # exact data: the endpoints of the first frame that sees each segment (round-off of an SVD)
    np.testing.assert_allclose(triangulate_segments(seg, R, t, K), ends, atol=1e-9)


def test_bad_input_raises():
    tracks, camera, _ = sphere_case(seed=0, step_deg=4.0)
    segs, _, _ = cube_case(seed=1)
    model = model_for(tracks, "turntable")
    with pytest.raises(ValueError, match="method must be one of"):
        initial_params("svd", tracks, camera, model)
    with pytest.raises(ValueError, match="give Segments"):
        initial_params("quan-kanade", tracks, camera, model)
    with pytest.raises(ValueError, match="give Tracks"):
        initial_params("tomasi-kanade", segs, camera, model_for(segs, "turntable"))
    with pytest.raises(ValueError, match="not built from these tracks"):
        initial_params("tomasi-kanade", tracks, camera, model_for(segs, "turntable"))
    with pytest.raises(ValueError, match="Tracks or Segments"):
        initial_params("plane", np.zeros((3, 4)), camera, model)
    with pytest.raises(ValueError, match="camera must be"):
        initial_params("plane", tracks, None, model)
    with pytest.raises(ValueError, match="probe_iterations"):
        initial_params("tomasi-kanade", tracks, camera, model, probe_iterations=0)
    assert set(METHODS) == {"plane", "tomasi-kanade", "quan-kanade", "oliensis", "two-view"}
