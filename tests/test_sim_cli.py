"""The turntable-sim command: outputs, refusals, one-line errors, --help."""

import json

import cv2
import numpy as np
import pytest

from turntable_sim.cli import build_parser, main
from turntable_sim.tracks import read_tracks_csv

TRUTH_KEYS = {"K", "image_size", "dist", "R_cam_table", "q_cam_table", "t", "c", "tilt_deg", "distance",
              "angles_deg", "grid", "points", "centres_px", "centroids_px"}


def run(capsys, *argv):
    """Exit status, stdout, stderr of the command (argparse's own exits included)."""
    try:
        code = main(list(argv))
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def test_grid_command_writes_frames_tracks_and_truth(tmp_path, capsys):
    out = tmp_path / "seq"
    code, _, err = run(capsys, "grid", "--out", str(out), "--frames", "3", "--seed", "2", "--noise", "0.1")
    assert code == 0, err
    names = sorted(p.name for p in out.iterdir())
    assert names == ["frame_000.png", "frame_001.png", "frame_002.png", "tracks.csv", "truth.json"]
    truth = json.loads((out / "truth.json").read_text())
    assert TRUTH_KEYS <= set(truth)
    assert truth["grid"] == {"rows": 7, "cols": 7, "pitch": 19.0, "dot_diameter": 9.5, "margin": 9.5, "units": "mm"}
    assert abs(truth["tilt_deg"] - 117.9) < 1e-9 and abs(truth["distance"] - 59.4 * 25.4) < 1e-9
    img = cv2.imread(str(out / "frame_001.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (480, 640) and img.dtype == np.uint8
    assert (out / "tracks.csv").read_text().splitlines()[0] == "frame,track,u,v"
    rows = read_tracks_csv(str(out / "tracks.csv"))
    assert rows.shape == (3 * 49, 4)
    e = rows[:, 2:] - np.array([truth["centres_px"][int(f)][int(i)] for f, i in rows[:, :2]])
    assert np.abs(e).max() < 6 * 0.1   # sigma 0.1 px, 294 draws: 6 sigma is never reached
    assert not any(p.name.startswith(".tmp") for p in out.iterdir())


def test_lines_tracks_only_writes_segments_and_no_images(tmp_path, capsys):
    out = tmp_path / "lines"
    code, _, err = run(capsys, "lines", "--out", str(out), "--tracks-only", "--quiet")
    assert code == 0 and err == ""
    assert sorted(p.name for p in out.iterdir()) == ["segments.csv", "truth.json"]
    assert (out / "segments.csv").read_text().splitlines()[0] == "frame,segment,u1,v1,u2,v2"
    assert json.loads((out / "truth.json").read_text())["images"] == [None] * 8


def test_refuses_non_empty_directory_unless_forced(tmp_path, capsys):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    code, _, err = run(capsys, "grid", "--out", str(out), "--frames", "2", "--quiet")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "not empty" in err
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    (out / "frame_009.png").write_bytes(b"stale")
    code, _, err = run(capsys, "grid", "--out", str(out), "--frames", "2", "--quiet", "--force")
    assert code == 0, err
    names = sorted(p.name for p in out.iterdir())
    assert names == ["frame_000.png", "frame_001.png", "notes.txt", "tracks.csv", "truth.json"]


@pytest.mark.parametrize("argv, words", [
    (["object", "--distance", "30"], "camera inside the object"),
    (["grid", "--tilt", "80"], "target out of view"),
    (["grid", "--f", "20000"], "target out of view"),
    (["object", "--grid", "3x3"], "does not apply"),
    (["grid", "--frames", "two"], "invalid int"),
    (["grid", "--preset", "szeliski93-sphere"], "is a object scene"),
    (["grid", "--dot-diameter", "30"], "dot_diameter"),
])
def test_impossible_rigs_and_bad_options_give_one_line_and_status_2(tmp_path, capsys, argv, words):
    out = tmp_path / "x"
    code, _, err = run(capsys, *argv, "--out", str(out), "--quiet")
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and words in err, err
    assert "Traceback" not in err
    assert not out.exists()      # nothing created on failure


def test_help_documents_every_option_and_the_file_formats(capsys):
    ap = build_parser()
    text = ap.format_help()
    for action in ap._actions:
        for opt in action.option_strings:
            assert opt in text
        assert action.help, action.dest
    for word in ("frame,track,u,v", "frame,segment,u1,v1,u2,v2", "truth.json", "szeliski93-calib",
                 "szeliski93-sphere", "szeliski93-cube-lines", "example"):
        assert word in text
    code, out, _ = run(capsys, "--help")
    assert code == 0 and "frame,track,u,v" in out


def test_verbose_prints_the_resolved_rig_and_excludes_quiet(tmp_path):
    from turntable_sim.cli import main
    import contextlib
    import io
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["grid", "--out", str(tmp_path / "a"), "--tracks-only", "--verbose"]) == 0
    lines = err.getvalue().splitlines()
    assert "tilt 117.9 deg" in lines[0] and "f 1536 px" in lines[0]  # the szeliski93-calib rig
    with contextlib.redirect_stderr(io.StringIO()), pytest.raises(SystemExit):
        main(["grid", "--out", str(tmp_path / "b"), "--quiet", "--verbose"])
