"""Property-based tests (hypothesis) of the file readers and the model's invariants (issue 9).

Readers: whatever bytes a ``tracks.csv``, ``segments.csv``, image, ``calib.json`` or command-line
string holds, the reader either returns a valid value or raises ``ValueError`` (never another
exception, which a command would turn into an "internal error"); what the writer writes reads back
bit for bit, in any row order.

Model: rotations round-trip and compose; the turntable and scale gauges leave every pixel unchanged;
and the stated policy for points behind the camera holds (below).

Policy for points behind the camera (P1 and P2): the projection is the algebraic one, so a point
behind the camera projects where its reflection through the projection centre does (finite, no NaN,
no exception); :meth:`TurntableModel.in_front` is the test that flags it, and ``reconstruct``
counts such observations in its message.
"""

from __future__ import annotations

import json
import string

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from calib.io import read_image
from calib.target import MM_PER_UNIT, parse_grid, parse_length_mm
from reconstruct.geometry.align import align_similarity
from reconstruct.geometry.model import TurntableModel, look_at
from reconstruct.geometry.projection import project_p1, project_p2
from reconstruct.geometry.rotations import (quat_from_matrix, quat_from_rotvec, quat_multiply, quat_normalize,
                                   quat_plus, quat_to_matrix, rz)
from reconstruct.geometry.rig import Camera
from reconstruct.features.tracks import Segments, Tracks, read_segments, read_tracks, write_segments, write_tracks

# Each property is cheap; 60 examples apiece keeps the module to a few seconds.
SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

# Closed-form rotations of O(1) entries agree to a few ulps of 1; 1e-12 leaves two orders of margin.
ROT_TOL = 1e-12
# Pixels of O(1e3) through a chain of ~10 float operations: 1e-8 px is ~1e3 ulps, far below any
# convention error (>= 1e-3 px).
PIXEL_TOL = 1e-8

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
pixel = st.floats(-1e4, 1e4, allow_nan=False)
ids = st.integers(0, 10 ** 6)


# -- strategies -----------------------------------------------------------------------------------------

@st.composite
def tracks_arrays(draw, max_rows=30):
    """A valid Tracks: unique (frame, track) pairs, any finite floats, optional sigma."""
    pairs = draw(st.lists(st.tuples(ids, ids), max_size=max_rows, unique=True))
    n = len(pairs)
    uv = draw(st.lists(st.tuples(finite, finite), min_size=n, max_size=n))
    with_sigma = draw(st.booleans())
    sigma = None
    if with_sigma:
        sigma = np.array(draw(st.lists(st.floats(1e-300, 1e300), min_size=n, max_size=n)), float)
    frame = np.array([p[0] for p in pairs], np.int64)
    track = np.array([p[1] for p in pairs], np.int64)
    return Tracks(frame, track, np.array(uv, float).reshape(n, 2), sigma)


@st.composite
def unit_quaternions(draw):
    q = np.array(draw(st.tuples(*[st.floats(-1, 1)] * 4)))
    assume(np.linalg.norm(q) > 1e-3)
    return q / np.linalg.norm(q)


csv_tokens = st.sampled_from(["0", "1", "7", "-1", "1.5", "nan", "inf", "-inf", "NaN", "1e400", "",
                              " 3 ", "+2", "0x10", "1,5", "\"4\"", "sigma", "frame", "track", "u", "v",
                              "é", "\x00", "1e-5", ".5", "5.", "-0.0"])


def _assert_valid_tracks(t: Tracks) -> None:
    assert t.uv.shape == (len(t), 2) and np.all(np.isfinite(t.uv))
    assert np.all(t.frame >= 0) and np.all(t.track >= 0)
    assert len({(int(f), int(k)) for f, k in zip(t.frame, t.track)}) == len(t)
    if t.sigma is not None:
        assert np.all(np.isfinite(t.sigma) & (t.sigma > 0))


# -- tracks.csv and segments.csv --------------------------------------------------------------------------

@SETTINGS
@given(tracks=tracks_arrays())
def test_tracks_round_trip_bit_for_bit(tracks, tmp_path):
    path = tmp_path / "tracks.csv"
    write_tracks(path, tracks)
    back, want = read_tracks(path), tracks.sorted()
    np.testing.assert_array_equal(back.frame, want.frame)
    np.testing.assert_array_equal(back.track, want.track)
    assert back.uv.tobytes() == want.uv.tobytes()  # bit for bit, -0.0 and subnormals included
    assert (back.sigma is None) == (want.sigma is None)
    if want.sigma is not None:
        assert back.sigma.tobytes() == want.sigma.tobytes()


@SETTINGS
@given(tracks=tracks_arrays(), seed=st.integers(0, 2 ** 32 - 1))
def test_tracks_any_row_order_reads_the_same(tracks, seed, tmp_path):
    path = tmp_path / "tracks.csv"
    write_tracks(path, tracks)
    header, *rows = path.read_text().splitlines()
    np.random.default_rng(seed).shuffle(rows)
    path.write_text("\n".join([header, *rows]) + "\n")
    back, want = read_tracks(path).sorted(), tracks.sorted()
    assert back.uv.tobytes() == want.uv.tobytes()
    np.testing.assert_array_equal(back.frame, want.frame)


@SETTINGS
@given(header=st.lists(csv_tokens, min_size=0, max_size=6),
       rows=st.lists(st.lists(csv_tokens, min_size=0, max_size=6), max_size=5))
def test_tracks_reader_on_any_table_returns_valid_tracks_or_value_error(header, rows, tmp_path):
    path = tmp_path / "tracks.csv"
    path.write_text("\n".join(",".join(r) for r in [header, *rows]) + "\n", encoding="utf-8")
    try:
        tracks = read_tracks(path)
    except ValueError:
        return
    assert [h.strip() for h in header][:4] == ["frame", "track", "u", "v"]
    _assert_valid_tracks(tracks)


@SETTINGS
@given(data=st.binary(max_size=200))
def test_tracks_reader_on_any_bytes_returns_valid_tracks_or_value_error(data, tmp_path):
    path = tmp_path / "tracks.csv"
    path.write_bytes(b"frame,track,u,v\n" + data)
    try:
        tracks = read_tracks(path)
    except ValueError:
        return
    _assert_valid_tracks(tracks)


@SETTINGS
@given(token=st.sampled_from(["nan", "NaN", "inf", "-inf", "+Infinity", "1e400", "-1e999"]),
       column=st.sampled_from([2, 3]))
def test_tracks_reader_refuses_every_spelling_of_non_finite(token, column, tmp_path):
    path = tmp_path / "tracks.csv"
    fields = ["0", "1", "10.0", "20.0"]
    fields[column] = token
    path.write_text("frame,track,u,v\n" + ",".join(fields) + "\n")
    with pytest.raises(ValueError, match="finite|not a number|NaN or inf"):
        read_tracks(path)


@SETTINGS
@given(pairs=st.lists(st.tuples(ids, ids), max_size=20, unique=True), data=st.data())
def test_segments_round_trip_bit_for_bit(pairs, data, tmp_path):
    n = len(pairs)
    coords = np.array(data.draw(st.lists(st.tuples(*[finite] * 4), min_size=n, max_size=n)),
                      float).reshape(n, 4)
    seg = Segments(np.array([p[0] for p in pairs], np.int64), np.array([p[1] for p in pairs], np.int64),
                   coords[:, :2], coords[:, 2:])
    path = tmp_path / "segments.csv"
    write_segments(path, seg)
    back, want = read_segments(path), seg.sorted()
    assert back.uv1.tobytes() == want.uv1.tobytes() and back.uv2.tobytes() == want.uv2.tobytes()
    np.testing.assert_array_equal(back.segment, want.segment)


@SETTINGS
@given(frame=st.lists(st.integers(-3, 3), max_size=6), data=st.data())
def test_tracks_constructor_accepts_valid_arrays_only(frame, data):
    n = len(frame)
    track = data.draw(st.lists(st.integers(-3, 3), min_size=n, max_size=n))
    uv = data.draw(st.lists(st.tuples(st.floats(allow_nan=True), st.floats(allow_nan=True)),
                            min_size=n, max_size=n))
    try:
        t = Tracks(np.array(frame, np.int64), np.array(track, np.int64), np.array(uv, float).reshape(n, 2))
    except ValueError:
        valid = (all(f >= 0 for f in frame) and all(k >= 0 for k in track)
                 and np.all(np.isfinite(np.array(uv, float))) and len(set(zip(frame, track))) == n)
        assert not valid
        return
    _assert_valid_tracks(t)


# -- images, calib.json, command-line strings ----------------------------------------------------------

@SETTINGS
@given(data=st.binary(max_size=300), suffix=st.sampled_from([".png", ".jpg", ".bmp", ".tif"]),
       png_header=st.booleans())
def test_read_image_on_any_bytes_returns_an_image_or_value_error(data, suffix, png_header, tmp_path):
    path = tmp_path / f"frame{suffix}"
    path.write_bytes((b"\x89PNG\r\n\x1a\n" if png_header else b"") + data)
    try:
        image = read_image(path)
    except ValueError as e:
        assert str(path) in str(e)
        return
    assert image.ndim == 2 and image.size > 0


json_values = st.recursive(st.none() | st.booleans() | st.floats() | st.integers(-10, 10) | st.text(max_size=3),
                           lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=3), inner,
                                                                                       max_size=3),
                           max_leaves=12)
CALIB = {"K": [[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]],
         "q_cam_table": [0.3826834323650898, 0.9238795325112867, 0.0, 0.0],
         "t": [0.0, 0.0, 400.0], "image_size": [640, 480], "dist": [0.0, 0.0, 0.0, 0.0, 0.0]}


@SETTINGS
@example(key="K", value={})
@given(key=st.sampled_from(sorted(CALIB)), value=json_values)
def test_calib_json_with_any_value_in_a_field_gives_a_camera_or_value_error(key, value):
    calib = json.loads(json.dumps(dict(CALIB, **{key: value})))  # JSON's own types only
    try:
        camera = Camera.from_calib_json(calib)
    except ValueError:
        return
    assert camera.f_px > 0 and camera.t_cam_table[2] > 0


@SETTINGS
@given(calib=json_values)
def test_calib_json_of_any_shape_gives_value_error(calib):
    with pytest.raises(ValueError):
        Camera.from_calib_json(calib)


@SETTINGS
@given(rows=st.integers(2, 500), cols=st.integers(2, 500), sep=st.sampled_from(["x", "X", "×", " x "]))
def test_parse_grid_round_trips(rows, cols, sep):
    assert parse_grid(f"{rows}{sep}{cols}") == (rows, cols)


@SETTINGS
@given(text=st.text(alphabet=string.printable + "×−", max_size=12))
def test_parse_grid_any_text_gives_two_counts_or_value_error(text):
    try:
        rows, cols = parse_grid(text)
    except ValueError:
        return
    assert rows >= 2 and cols >= 2


@SETTINGS
@given(value=st.floats(1e-6, 1e6), unit=st.sampled_from(sorted(MM_PER_UNIT)))
def test_parse_length_converts_every_unit(value, unit):
    # repr round-trips the float exactly; one multiplication rounds once (half an ulp)
    assert parse_length_mm(f"{value!r}{unit}") == pytest.approx(value * MM_PER_UNIT[unit], rel=1e-15)


@SETTINGS
@given(text=st.text(alphabet=string.printable, max_size=12))
def test_parse_length_any_text_gives_a_positive_length_or_value_error(text):
    try:
        mm = parse_length_mm(text)
    except ValueError:
        return
    assert np.isfinite(mm) and mm > 0


# -- rotations ------------------------------------------------------------------------------------------

@SETTINGS
@given(q=unit_quaternions(), scale=st.floats(1e-3, 1e3))
def test_quaternion_matrix_is_a_rotation_and_matches_scipy(q, scale):
    R = quat_to_matrix(scale * q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=ROT_TOL)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=ROT_TOL)
    np.testing.assert_allclose(R, Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix(), atol=ROT_TOL)


@SETTINGS
@given(q=unit_quaternions())
def test_matrix_to_quaternion_round_trip(q):
    back = quat_from_matrix(quat_to_matrix(q))
    # the same rotation up to the sign of q: quat_from_matrix picks w >= 0. scipy's matrix-to-
    # quaternion loses ~1e-8 relative only when w is tiny and the sign choice flips; compare both signs
    assert back[0] >= 0
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-9


@SETTINGS
@given(a=unit_quaternions(), b=unit_quaternions())
def test_product_composes_like_matrices(a, b):
    np.testing.assert_allclose(quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b),
                               atol=ROT_TOL)


@SETTINGS
@given(rotvec=st.tuples(*[st.floats(-3.0, 3.0)] * 3))
def test_rotvec_round_trip(rotvec):
    rotvec = np.array(rotvec)
    assume(np.linalg.norm(rotvec) < np.pi - 1e-3)  # beyond pi the axis-angle vector is not unique
    q = quat_from_rotvec(rotvec)
    back = Rotation.from_quat(q[[1, 2, 3, 0]]).as_rotvec()
    np.testing.assert_allclose(back, rotvec, atol=1e-10)  # scipy's arctan2 path: ~1e-15, margin


@SETTINGS
@given(q=unit_quaternions(), delta=st.tuples(*[st.floats(-10, 10)] * 3))
def test_manifold_plus_stays_unit_and_zero_step_is_identity(q, delta):
    assert np.linalg.norm(quat_plus(q, np.array(delta))) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_array_equal(quat_plus(q, np.zeros(3)), q)


@SETTINGS
@given(a=st.floats(-10, 10), b=st.floats(-10, 10))
def test_rz_composes_and_is_the_z_quaternion(a, b):
    np.testing.assert_allclose(rz(a) @ rz(b), rz(a + b), atol=ROT_TOL * 10)  # angles up to 20 rad
    np.testing.assert_allclose(rz(a), quat_to_matrix([np.cos(a / 2), 0, 0, np.sin(a / 2)]), atol=ROT_TOL * 10)


@SETTINGS
@given(q=unit_quaternions())
def test_normalize_keeps_the_rotation(q):
    np.testing.assert_allclose(quat_to_matrix(quat_normalize(-q)), quat_to_matrix(q), atol=ROT_TOL)


# -- projections: the behind-the-camera policy ---------------------------------------------------------

point = st.tuples(st.floats(-100, 100), st.floats(-100, 100), st.floats(-100, 100))


@SETTINGS
@given(x=point, f=st.floats(10, 5000))
def test_p1_behind_the_camera_projects_like_its_reflection(x, f):
    x = np.array(x)
    assume(abs(x[2]) > 1e-3)
    u = project_p1(x, f, (320.0, 240.0))
    assert np.all(np.isfinite(u))
    np.testing.assert_allclose(u, project_p1(-x, f, (320.0, 240.0)), rtol=1e-12, atol=PIXEL_TOL)


@SETTINGS
@given(x=point, t_z=st.floats(50, 5000), s=st.floats(0.1, 10))
def test_p2_behind_the_camera_projects_like_its_reflection(x, t_z, s):
    # P2 projects from the centre 1/eta behind its frame: the reflection is through that centre
    x, eta = np.array(x), 1.0 / t_z
    w = 1.0 + eta * x[2]
    assume(abs(w) > 1e-3)
    mirrored = np.array([-x[0], -x[1], -2.0 * t_z - x[2]])
    np.testing.assert_allclose(project_p2(x, s, eta, (0.0, 0.0)), project_p2(mirrored, s, eta, (0.0, 0.0)),
                               rtol=1e-9, atol=PIXEL_TOL * 1e2)  # 1/w for |w| >= 1e-3 amplifies rounding


def _turntable_scene(projection, xyz, theta, eye):
    n_points, n_frames = len(xyz), len(theta)
    ipoint, iframe = (a.ravel() for a in np.meshgrid(np.arange(n_points), np.arange(n_frames), indexing="ij"))
    model = TurntableModel(ipoint, iframe, np.zeros((ipoint.size, 2)), projection=projection)
    R_cam_table, t_cam_table = look_at(eye)
    values = dict(xyz=xyz, theta=theta, q_cam_table=quat_from_matrix(R_cam_table), c=[0.0, 0.0, 0.0],
                  pp=[319.5, 239.5])
    if projection == "p1":
        values.update(t=t_cam_table, f=800.0)
    else:
        values.update(t_xy=t_cam_table[:2], s=800.0 / t_cam_table[2], eta=1.0 / t_cam_table[2])
    return model, model.initial_params(**values)


@SETTINGS
@given(projection=st.sampled_from(["p1", "p2"]), seed=st.integers(0, 2 ** 32 - 1),
       spread=st.floats(10, 2000))
def test_in_front_flags_exactly_the_points_behind_the_camera(projection, seed, spread):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-spread, spread, size=(12, 3))
    model, params = _turntable_scene(projection, xyz, np.radians([0.0, 30.0, 95.0]), [0.0, -300.0, 300.0])
    R, t = model.cam_from_object(params)
    z_cam = np.einsum("nab,nb->na", R[model.iframe], params.points[model.ipoint])[:, 2] + t[model.iframe, 2]
    assume(np.all(np.abs(z_cam) > 1e-6 * spread))
    np.testing.assert_array_equal(model.in_front(params), z_cam > 0)
    assert np.all(np.isfinite(model.project(params)))  # behind: finite pixels, flagged, not raised


# -- gauge invariances of the model ---------------------------------------------------------------------

@SETTINGS
@given(projection=st.sampled_from(["p1", "p2"]), alpha=st.floats(-np.pi, np.pi), seed=st.integers(0, 2 ** 16))
def test_turning_the_object_against_the_angles_changes_no_pixel(projection, alpha, seed):
    """Turntable gauge: object points turned by Rz(alpha) seen at angles theta - alpha."""
    rng = np.random.default_rng(seed)
    xyz, theta = rng.uniform(-50, 50, size=(10, 3)), np.radians([0.0, 10.0, 25.0, 40.0])
    model, params = _turntable_scene(projection, xyz, theta, [0.0, -400.0, 300.0])
    turned = model.with_value(model.with_value(params, "xyz", xyz @ rz(alpha).T), "theta", theta - alpha)
    np.testing.assert_allclose(model.project(turned), model.project(params), atol=PIXEL_TOL)


@SETTINGS
@given(scale=st.floats(0.01, 100), seed=st.integers(0, 2 ** 16))
def test_scaling_the_scene_changes_no_pixel(scale, seed):
    """Scale gauge of P1: points, c and t scaled together."""
    rng = np.random.default_rng(seed)
    xyz, theta = rng.uniform(-50, 50, size=(10, 3)), np.radians([0.0, 10.0, 25.0])
    model, params = _turntable_scene("p1", xyz, theta, [0.0, -400.0, 300.0])
    scaled = model.with_value(model.with_value(params, "xyz", scale * xyz), "t", scale * model.value(params, "t"))
    np.testing.assert_allclose(model.project(scaled), model.project(params), rtol=1e-12, atol=PIXEL_TOL)


@SETTINGS
@given(q=unit_quaternions(), scale=st.floats(0.01, 100), shift=st.tuples(*[st.floats(-1e3, 1e3)] * 3),
       seed=st.integers(0, 2 ** 16))
def test_similarity_alignment_undoes_any_similarity(q, scale, shift, seed):
    X = np.random.default_rng(seed).normal(size=(20, 3)) * 50
    Y = scale * X @ quat_to_matrix(q).T + np.array(shift)
    # the error is relative to the truth's size (scale * 50) and the shift (1e3): 1e-9 of that
    assert align_similarity(X, Y).rms < 1e-9 * (50 * scale + 1e3)
