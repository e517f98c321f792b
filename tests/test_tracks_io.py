"""tracks.csv / segments.csv: round trips, atomic writing, and every bad-file case."""

import os

import numpy as np
import pytest

from reconstruct.features.tracks import (Segments, Tracks, read_segments, read_tracks, write_segments,
                                write_tracks)
from turntable_sim.presets import simulate
from turntable_sim.tracks import write_csv_atomic


def random_tracks(rng, n_frames=7, n_tracks=11, with_sigma=False):
    """Every track seen in a random subset of frames, rows shuffled."""
    frame, track = np.meshgrid(np.arange(n_frames), np.arange(n_tracks), indexing="ij")
    keep = rng.random(frame.shape) < 0.7
    frame, track = frame[keep], track[keep]
    order = rng.permutation(frame.size)
    frame, track = frame[order], track[order]
    uv = rng.uniform(-0.5, 639.5, (frame.size, 2)) * rng.choice([1.0, 1e-7, 1e3], (frame.size, 1))
    sigma = rng.uniform(0.05, 2.0, frame.size) if with_sigma else None
    return Tracks(frame, track, uv, sigma)


def write_text(tmp_path, text, name="tracks.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("with_sigma", [False, True])
def test_round_trip_is_exact(tmp_path, with_sigma):
    tracks = random_tracks(np.random.default_rng(1), with_sigma=with_sigma)
    path = tmp_path / "tracks.csv"
    write_tracks(path, tracks)
    back = read_tracks(path)
    want = tracks.sorted()
    np.testing.assert_array_equal(back.frame, want.frame)
    np.testing.assert_array_equal(back.track, want.track)
    np.testing.assert_array_equal(back.uv, want.uv)  # shortest-repr floats: bit-exact
    if with_sigma:
        np.testing.assert_array_equal(back.sigma, want.sigma)
    else:
        assert back.sigma is None


def test_segments_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(2)
    n = 25
    frame, segment = rng.integers(0, 5, n), rng.permutation(n)
    seg = Segments(frame, segment, rng.normal(300, 100, (n, 2)), rng.normal(300, 100, (n, 2)))
    path = tmp_path / "segments.csv"
    write_segments(path, seg)
    back = read_segments(path)
    want = seg.sorted()
    for name in ("frame", "segment", "uv1", "uv2"):
        np.testing.assert_array_equal(getattr(back, name), getattr(want, name))


def test_empty_tracks_round_trip(tmp_path):
    path = tmp_path / "tracks.csv"
    write_tracks(path, Tracks.empty())
    assert path.read_text() == "frame,track,u,v\n"
    back = read_tracks(path)
    assert len(back) == 0 and back.uv.shape == (0, 2) and back.n_tracks == 0


def test_reader_keeps_file_order_and_reads_sigma(tmp_path):
    path = write_text(tmp_path, "frame,track,u,v,sigma\n"
                                "2,0,1.5,2.5,0.5\n"
                                "0,0,3,4,0.25\n"
                                "\n"
                                "1,7,-0.5,1e2,1\n")
    t = read_tracks(path)
    np.testing.assert_array_equal(t.frame, [2, 0, 1])
    np.testing.assert_array_equal(t.track, [0, 0, 7])
    np.testing.assert_array_equal(t.uv, [[1.5, 2.5], [3, 4], [-0.5, 100]])
    np.testing.assert_array_equal(t.sigma, [0.5, 0.25, 1.0])
    assert t.track_lengths() == {0: 2, 7: 1}


@pytest.mark.parametrize("header", ["frame,track,u,v,quality", "frame,track,u,v,sigma,quality",
                                    "frame,track,u,v,sgima"])
def test_reader_rejects_unknown_extra_columns(tmp_path, header):
    # issue 9: a tracks file with extra columns is bad input; only the documented sigma may follow
    n_fields = header.count(",") + 1
    path = write_text(tmp_path, header + "\n" + ",".join(["1"] * n_fields) + "\n")
    with pytest.raises(ValueError, match="unexpected column"):
        read_tracks(path)


def test_write_is_atomic_and_leaves_no_temp_file(tmp_path, monkeypatch):
    path = write_text(tmp_path, "frame,track,u,v\n0,0,1,1\n")
    before = path.read_text()

    def broken_replace(src, dst):
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="simulated"):
        write_tracks(path, random_tracks(np.random.default_rng(3)))
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tracks.csv"]


def test_written_file_has_ordinary_permissions(tmp_path):
    path = tmp_path / "tracks.csv"
    write_tracks(path, random_tracks(np.random.default_rng(4)))
    umask = os.umask(0)
    os.umask(umask)
    assert (path.stat().st_mode & 0o777) == (0o666 & ~umask)


BAD_TRACK_FILES = {
    "empty file": ("", r"the file is empty"),
    "missing column": ("frame,track,u\n0,0,1\n", r"missing column 'v'"),
    "misnamed column": ("frame,track,x,v\n0,0,1,2\n", r"column 3 is named 'x', expected 'u'"),
    "upper case": ("Frame,track,u,v\n0,0,1,2\n", r"column 1 is named 'Frame', expected 'frame'"),
    "columns swapped": ("track,frame,u,v\n0,0,1,2\n", r"column 2 is 'frame' but must be column 1"),
    "empty extra column name": ("frame,track,u,v,\n0,0,1,2,\n", r"column 5 has an empty name"),
    "repeated column": ("frame,track,u,v,u\n0,0,1,2,3\n", r"column 5 repeats the name 'u'"),
    "row with an extra field": ("frame,track,u,v\n0,0,1,2\n1,0,1,2,9\n",
                                r"line 3: 5 fields, expected 4"),
    "row with a missing field": ("frame,track,u,v\n0,0,1\n", r"line 2: 3 fields, expected 4"),
    "non-numeric u": ("frame,track,u,v\n0,0,abc,2\n", r"line 2, column 'u': 'abc' is not a number"),
    "empty v": ("frame,track,u,v\n0,0,1,\n", r"line 2, column 'v': '' is not a number"),
    "nan": ("frame,track,u,v\n0,0,nan,2\n", r"column 'u': 'nan' is not finite"),
    "inf": ("frame,track,u,v\n0,0,1,-inf\n", r"column 'v': '-inf' is not finite"),
    "float frame": ("frame,track,u,v\n0.0,0,1,2\n", r"column 'frame': '0.0' is not an integer"),
    "negative track": ("frame,track,u,v\n0,-3,1,2\n", r"column 'track': '-3' is negative"),
    "underscore digits": ("frame,track,u,v\n0,0,1_0,2\n", r"'1_0' is not a number"),
    "duplicated pair": ("frame,track,u,v\n0,1,1,2\n1,1,1,2\n0,1,5,6\n",
                        r"lines 2 and 4: \(frame, track\) = \(0, 1\) occurs twice"),
    "sigma zero": ("frame,track,u,v,sigma\n0,0,1,2,0\n", r"column 'sigma': '0' must be > 0"),
    "sigma text": ("frame,track,u,v,sigma\n0,0,1,2,big\n", r"column 'sigma': 'big' is not a number"),
}


@pytest.mark.parametrize("case", sorted(BAD_TRACK_FILES))
def test_bad_tracks_file_raises_value_error_naming_the_problem(tmp_path, case):
    text, message = BAD_TRACK_FILES[case]
    path = write_text(tmp_path, text)
    with pytest.raises(ValueError, match=message) as info:
        read_tracks(path)
    assert str(path) in str(info.value)


def test_binary_file_raises_value_error(tmp_path):
    path = tmp_path / "tracks.csv"
    path.write_bytes(b"frame,track,u,v\n\xff\xfe\x00\x01\n")
    with pytest.raises(ValueError, match="not a readable UTF-8 CSV file"):
        read_tracks(path)


BAD_SEGMENT_FILES = {
    "tracks header": ("frame,track,u,v\n", r"column 2 is named 'track', expected 'segment'"),
    "missing v2": ("frame,segment,u1,v1,u2\n0,0,1,2,3\n", r"missing column 'v2'"),
    "non-numeric": ("frame,segment,u1,v1,u2,v2\n0,0,1,2,3,?\n", r"column 'v2': '\?' is not a number"),
    "duplicated pair": ("frame,segment,u1,v1,u2,v2\n3,4,1,2,3,4\n3,4,1,2,3,4\n",
                        r"\(frame, segment\) = \(3, 4\) occurs twice"),
}


@pytest.mark.parametrize("case", sorted(BAD_SEGMENT_FILES))
def test_bad_segments_file_raises_value_error(tmp_path, case):
    text, message = BAD_SEGMENT_FILES[case]
    with pytest.raises(ValueError, match=message):
        read_segments(write_text(tmp_path, text, "segments.csv"))


@pytest.mark.parametrize("kwargs, message", [
    (dict(frame=[0, 1], track=[0], uv=[[0, 0], [1, 1]]), r"track must have shape \(2,\)"),
    (dict(frame=[0.0], track=[0], uv=[[0, 0]]), r"frame must be an integer array"),
    (dict(frame=[0], track=[-1], uv=[[0, 0]]), r"track must be >= 0"),
    (dict(frame=[0], track=[0], uv=[[0, 0, 0]]), r"uv must have shape \(1, 2\)"),
    (dict(frame=[0], track=[0], uv=[[np.nan, 0]]), r"uv contains NaN or inf"),
    (dict(frame=[0, 0], track=[5, 5], uv=[[0, 0], [1, 1]]),
     r"\(frame, track\) = \(0, 5\) occurs more than once"),
    (dict(frame=[0], track=[0], uv=[[0, 0]], sigma=[-1.0]), r"sigma must be finite and > 0"),
])
def test_tracks_constructor_validates(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Tracks(**kwargs)


def test_writer_rejects_non_tracks(tmp_path):
    with pytest.raises(ValueError, match="tracks must be a Tracks"):
        write_tracks(tmp_path / "t.csv", {"frame": [0]})
    assert not (tmp_path / "t.csv").exists()


def test_reads_the_simulators_tracks_file(tmp_path):
    sim = simulate("object", "szeliski93-sphere", tracks_only=True, seed=2, noise=0.5)
    path = tmp_path / "tracks.csv"
    write_csv_atomic(str(path), "frame,track,u,v", sim.tracks)
    t = read_tracks(path)
    np.testing.assert_array_equal(t.frame, sim.tracks[:, 0].astype(int))
    np.testing.assert_array_equal(t.track, sim.tracks[:, 1].astype(int))
    np.testing.assert_allclose(t.uv, sim.tracks[:, 2:4], atol=5e-7)  # the simulator writes 6 decimals
