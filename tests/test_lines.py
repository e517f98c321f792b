"""Line segments as endpoint observations (reconstruct.scan.lines): whitening, Jacobians, the slide test,
error measures, reconstruction of the cube-lines scene against the truth, PLY line sets."""

import numpy as np
import pytest

from reconstruct.geometry.line_align import align_to_lines, point_to_line_3d
from reconstruct.output.ply_lines import write_ply_lines
from reconstruct.scan.inputs import (build_model, perpendicular_px, segment_problem_inputs, segments_from_point_pairs)
from reconstruct.scan.lines import LineSfmOptions, LineTruth, reconstruct_segments, truth_errors
from reconstruct.scan.starts import flat_start
from reconstruct.geometry.model import dense_jacobian, plus_active
from reconstruct.geometry.rig import Camera
from reconstruct.features.tracks import Segments, Tracks
from turntable_sim.presets import simulate


def cube_sim(noise=0.0, slide=0.0, seed=1, **kw):
    sim = simulate("lines", "szeliski93-cube-lines", seed=seed, noise=noise, slide=slide,
                   tracks_only=True, **kw)
    s = sim.segments
    segs = Segments(s[:, 0].astype(int), s[:, 1].astype(int), s[:, 2:4], s[:, 4:6])
    return segs, sim.truth


def truth_camera(truth):
    K = truth["K"]
    return Camera(K[0][0], (K[0][2], K[1][2]), tuple(truth["q_cam_table"]), tuple(truth["t"]))


# -- observations -----------------------------------------------------------------------------------

def test_inputs_layout_and_whitening():
    segs, _ = cube_sim()
    tracks = Tracks([0, 1, 1, 2], [7, 7, 9, 9], [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [7.0, 8.0]])
    inp = segment_problem_inputs(segs, tracks, sigma_px=0.5)
    assert inp.n_track_points == 2 and inp.segment_ids.size == 15 and inp.n_points == 32
    assert inp.n_frames == 8                 # frames 0..7 of the segments, tracks inside them
    e = inp.is_endpoint
    d = np.r_[segs.uv2 - segs.uv1, segs.uv2 - segs.uv1]
    d /= np.linalg.norm(d, axis=1)[:, None]
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    C = np.einsum("nba,nbc->nac", inp.sqrt_info[e], inp.sqrt_info[e])
    c_perp = 0.5 ** -2
    expected = c_perp * (n[:, :, None] * n[:, None]) + inp.c_par_ratio * c_perp * (d[:, :, None] * d[:, None])
    np.testing.assert_allclose(C, expected, atol=1e-12)   # eq. 14 exactly, up to rounding
    assert inp.c_par_ratio < 0.005
    np.testing.assert_array_equal(inp.sqrt_info[~e], np.tile(np.eye(2) / 0.5, (4, 1, 1)))
    # uv1 observes endpoint 0 of its segment, uv2 endpoint 1
    ends = inp.endpoint_index()
    k = np.flatnonzero(e)[0]
    assert inp.ipoint[k] == ends[0, 0] and np.allclose(inp.uv[k], segs.uv1[0])


def test_bad_inputs_raise():
    segs, _ = cube_sim()
    with pytest.raises(ValueError, match="segments, tracks or both"):
        segment_problem_inputs()
    with pytest.raises(ValueError, match="c_par_ratio"):
        segment_problem_inputs(segs, c_par_ratio=0.005)
    with pytest.raises(ValueError, match="Segments"):
        segment_problem_inputs(segments=np.zeros((3, 6)))
    zero = Segments([0, 1], [0, 0], [[1.0, 1.0], [2.0, 2.0]], [[1.0, 1.0], [3.0, 2.0]])
    with pytest.raises(ValueError, match="zero length"):
        segment_problem_inputs(zero)
    once = Segments([0], [0], [[1.0, 1.0]], [[2.0, 1.0]])
    with pytest.raises(ValueError, match="two or more frames"):
        segment_problem_inputs(once)


def test_segments_from_point_pairs():
    tracks = Tracks([0, 0, 0, 1, 1], [0, 1, 2, 0, 1], np.arange(10.0).reshape(5, 2))
    segs = segments_from_point_pairs(tracks)
    np.testing.assert_array_equal(segs.frame, [0, 1])
    np.testing.assert_array_equal(segs.segment, [0, 0])
    np.testing.assert_array_equal(segs.uv2[1], tracks.uv[4])


# -- Jacobians and the slide test ---------------------------------------------------------------------

# Central differences with H = 1e-6 on residuals of O(100) whitened pixels: rounding ~eps|r|/H ~ 1e-8,
# truncation ~H^2; 1e-6 relative to the largest entry separates a right Jacobian from a wrong one.
H = 1e-6


@pytest.mark.parametrize("motion", ["turntable", "rigid"])
def test_line_jacobian_central_differences(motion):
    segs, truth = cube_sim(noise=0.3, slide=0.1, frames=4)
    inp = segment_problem_inputs(segs, sigma_px=0.3)
    model = build_model(inp, motion, "p2")
    p = flat_start(inp, model, truth_camera(truth))
    rng = np.random.default_rng(0)
    p.points += rng.normal(scale=5.0, size=p.points.shape)      # away from the flat start
    p.frames[:, 0] += 0.05 * rng.normal(size=len(p.frames)) if motion == "turntable" else 0.0
    J = dense_jacobian(model, p)
    num = np.zeros_like(J)
    for c in range(J.shape[1]):
        step = np.zeros(J.shape[1])
        step[c] = H
        rp = model.evaluate(plus_active(model, p, step), jacobians=False).residuals.ravel()
        rm = model.evaluate(plus_active(model, p, -step), jacobians=False).residuals.ravel()
        num[:, c] = (rp - rm) / (2 * H)
    assert np.max(np.abs(J - num)) < 1e-6 * np.max(np.abs(J))


def test_sliding_along_the_line_is_cheap():
    segs, truth = cube_sim(frames=4)
    inp = segment_problem_inputs(segs, sigma_px=0.5)
    model = build_model(inp, "turntable", "p2")
    cam = truth_camera(truth)
    p = flat_start(inp, model, cam)
    p.points[...] = np.asarray(truth["points"])
    p.frames[:, 0] = np.radians(truth["angles_deg"])
    base = model.evaluate(p, jacobians=False).residuals
    assert np.max(np.abs(base)) < 1e-4           # zero noise: the truth fits to the csv's 6 decimals
    ends = np.asarray(truth["points"])[np.asarray(truth["segments"])]
    for s in range(len(ends)):
        d = ends[s, 1] - ends[s, 0]
        d /= np.linalg.norm(d)
        across = np.cross(d, ends[s, 0] - truth_centre(truth))   # perpendicular to the line and the view
        across /= np.linalg.norm(across)
        for step, name in ((d, "along"), (across, "across")):
            q = p.copy()
            q.points[inp.endpoint_index()[s, 0]] += 1.0 * step
            cost = 0.5 * np.sum(model.evaluate(q, jacobians=False).residuals ** 2)
            if name == "along":
                along_cost = cost
            else:
                across_cost = cost
        # image displacement along the observed line costs c_par / c_perp = 0.001 of one across it;
        # the 3D moves differ in image length, so allow the 0.5 % of the issue
        assert along_cost < 0.005 * across_cost


def truth_centre(truth):
    """Camera centre in the object frame at frame 0 (rotation 0): -R_ct^T t."""
    R = np.asarray(truth["R_cam_table"])
    return -R.T @ np.asarray(truth["t"])


# -- error measures -----------------------------------------------------------------------------------

def test_perpendicular_distance():
    segs = Segments([0, 1], [0, 0], [[0.0, 0.0], [0.0, 0.0]], [[10.0, 0.0], [0.0, 10.0]])
    inp = segment_problem_inputs(segs)
    pred = inp.uv.copy()
    pred[inp.is_endpoint] += [[3.0, 2.0], [3.0, 2.0], [3.0, 2.0], [3.0, 2.0]]
    dist = np.abs(perpendicular_px(inp, pred))
    # ordering: uv1 of frames 0, 1 then uv2 of frames 0, 1; horizontal line -> 2, vertical -> 3
    np.testing.assert_allclose(dist, [2.0, 3.0, 2.0, 3.0])


def test_align_to_lines_recovers_a_similarity_despite_slides():
    _, truth = cube_sim()
    ends = np.asarray(truth["points"])[np.asarray(truth["segments"])]
    rng = np.random.default_rng(3)
    slide = rng.uniform(-0.3, 0.3, size=(len(ends), 2, 1))
    slid = ends + slide * (ends[:, 1:] - ends[:, :1])          # endpoints moved along their lines
    from scipy.spatial.transform import Rotation
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    est = (slid @ R.T) * 0.01 + [1.0, 2.0, 3.0]
    a = align_to_lines(est, ends)
    assert a.rms_lines < 1e-6                 # exact up to the least-squares tolerance
    assert np.max(np.abs(point_to_line_3d(a.aligned_ends.reshape(-1, 3), np.repeat(ends, 2, 0)))) < 1e-5
    p = align_to_lines(est, ends, kind="projective")
    assert p.rms_lines < 1e-6


# -- reconstruction -----------------------------------------------------------------------------------

def test_cube_lines_zero_noise_exact():
    segs, truth = cube_sim()
    inp = segment_problem_inputs(segs, sigma_px=0.5)
    cam, lt = truth_camera(truth), LineTruth.from_sim_truth(truth)
    res = reconstruct_segments(inp, cam, LineSfmOptions("turntable"))
    assert res.usable, res.message
    assert truth_errors(inp, res.params, lt)["err3d_lines"] < 1e-4   # exact data (6-decimal csv)
    assert res.perpendicular_rms_px() < 1e-5
    np.testing.assert_allclose(np.degrees(res.params.frames[:, 0]), truth["angles_deg"], atol=1e-6)
    start = flat_start(inp, res.model, cam)
    assert truth_errors(inp, start, lt)["err3d_lines"] > 10           # it did start from the plane


def test_cube_lines_noise_matches_injected():
    """sigma 0.5 px with endpoints sliding 10 % along the segments: the perpendicular residuals
    match the injected noise (counting the along-line dof as fitted by the weak along terms)."""
    sigmas, errors = [], []
    for seed in (1, 2, 3):
        segs, truth = cube_sim(noise=0.5, slide=0.1, seed=seed)
        inp = segment_problem_inputs(segs, sigma_px=0.5)
        res = reconstruct_segments(inp, truth_camera(truth), LineSfmOptions("turntable"))
        assert res.usable, res.message
        perp = perpendicular_px(inp, res.model.project(res.params))
        n_active = int(res.model.point_active.sum() + res.model.frame_active.sum())
        dof = perp.size - (n_active - 2 * inp.segment_ids.size)   # endpoint slides ride on c_par
        sigmas.append(np.sqrt(np.sum(perp ** 2) / dof))
        errors.append(align_to_lines(res.segments_xyz(), np.asarray(truth["points"])[np.asarray(
            truth["segments"])]).rms_lines)
    # 3 x ~170 dof: the pooled estimate has a relative std ~3 %; 15 % allows 5 of them
    assert abs(np.mean(sigmas) / 0.5 - 1) < 0.15
    assert np.mean(errors) < 10.0             # a cube of side 100 seen 90 px across, 28 deg in all


def test_points_and_segments_together():
    sim = simulate("object", "szeliski93-sphere", seed=2, noise=0.0, tracks_only=True, step_deg=2.0)
    t = sim.tracks
    tracks = Tracks(t[:, 0].astype(int), t[:, 1].astype(int), t[:, 2:4])
    lines = segments_from_point_pairs(Tracks(tracks.frame, tracks.track, tracks.uv))
    half = Tracks(*(a[tracks.track >= 48] for a in (tracks.frame, tracks.track, tracks.uv)))
    part = Segments(*(a[lines.segment < 24] for a in (lines.frame, lines.segment, lines.uv1, lines.uv2)))
    inp = segment_problem_inputs(part, half, sigma_px=0.1)
    pts = np.asarray(sim.truth["points"])
    truth = LineTruth(points=pts, segments=pts.reshape(-1, 2, 3))
    res = reconstruct_segments(inp, truth_camera(sim.truth), LineSfmOptions("turntable"), truth=truth)
    assert res.usable, res.message
    assert res.history[-1]["err3d_points"] < 1e-4 and res.history[-1]["err3d_lines"] < 1e-4


def test_write_ply_lines(tmp_path):
    path = tmp_path / "points.ply"
    segs = np.arange(12.0).reshape(2, 2, 3)
    write_ply_lines(path, np.zeros((3, 3)), segs)
    text = path.read_text().splitlines()
    assert "element vertex 7" in text and "element edge 2" in text
    assert text[-2:] == ["3 4", "5 6"]
    import trimesh
    mesh = trimesh.load(path, process=False)
    assert len(mesh.vertices) == 7
    with pytest.raises(ValueError, match="segments_xyz"):
        write_ply_lines(path, None, np.zeros((2, 3)))
    assert path.read_text().splitlines()[-1] == "5 6"         # a refused write leaves the file alone


def test_result_views_for_reports():
    segs, truth = cube_sim(frames=4)
    inp = segment_problem_inputs(segs, sigma_px=0.5)
    res = reconstruct_segments(inp, truth_camera(truth), LineSfmOptions("turntable", max_iterations=3))
    so = res.segment_observations()
    assert so["observed"].shape == (len(segs), 2, 2) == so["predicted"].shape
    k = np.flatnonzero((so["frame"] == segs.frame[5]) & (so["segment"] == segs.segment[5]))[0]
    np.testing.assert_array_equal(so["observed"][k], [segs.uv1[5], segs.uv2[5]])
    obs = res.observations()
    assert obs["uv_predicted"].shape == inp.uv.shape and obs["is_endpoint"].all()
    import json
    out = json.loads(json.dumps(res.to_json(), allow_nan=False))   # as export.write_all needs
    assert len(out["segments"]) == 15 and len(out["angles_deg"]) == 4
    centres = res.camera_centres_in_obj()
    assert centres.shape == (4, 3)
