"""The turntable-scan command: outputs, exit codes and one-line errors."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from helpers_bench import robustness
from reconstruct.scan.cli import EXIT_BAD_INPUT, EXIT_NOT_USABLE, EXIT_OK, main
from turntable_sim.cli import main as sim_main


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    """turntable-sim tracks of the 4-degree sphere test (truth.json doubles as calib.json: it has
    the calibration keys K, dist, q_cam_table, t, image_size)."""
    out = tmp_path_factory.mktemp("seq") / "sphere"
    assert sim_main(["object", "--out", str(out), "--tracks-only", "--step", "4", "--noise", "0.3",
                     "--seed", "3", "--quiet"]) == 0
    return out


def run(argv, capsys):
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    return code, err


def test_tracks_with_calibration_writes_every_output(seq, tmp_path, capsys):
    out = tmp_path / "scan"
    code, err = run([seq / "tracks.csv", "--out", out, "--calibration", seq / "truth.json",
                     "--truth", seq / "truth.json", "--quiet"], capsys)
    assert code == EXIT_OK and err == ""
    names = {p.name for p in out.iterdir()}
    # no images: no surface (mesh.ply) and no transforms.json (its file_paths would name nothing)
    assert names == {"scan.json", "points.ply", "hull.ply", "cameras.txt", "images.txt",
                     "points3D.txt"}
    scan = json.loads((out / "scan.json").read_text())
    truth = json.loads((seq / "truth.json").read_text())
    # 0.1 deg: 96 points at 0.3 px noise give angles to a few hundredths of a degree
    np.testing.assert_allclose(scan["angles_deg"], truth["angles_deg"], atol=0.1)
    # 2x the Cramér-Rao bound of this draw's sphere (turntable, 4 deg, sigma 0.3: 1.06)
    assert scan["err3d"]["similarity"] < 2 * robustness.sphere_bound("turntable", 4.0, 0.3, seed=3)
    assert {"rms_px", "iterations", "history", "rejected", "points", "f_px"} <= set(scan)
    assert scan["history"][-1]["err3d_similarity"] == pytest.approx(scan["err3d"]["similarity"], rel=1e-6)


def test_report_is_written_from_the_result(seq, tmp_path, capsys):
    code, err = run([seq / "tracks.csv", "--out", tmp_path / "s", "--calibration", seq / "truth.json",
                     "--truth", seq / "truth.json", "--report", tmp_path / "report", "--quiet"], capsys)
    assert code == EXIT_OK, err
    assert (tmp_path / "report" / "report.html").is_file()
    rows = {r["name"]: r for r in json.loads((tmp_path / "report" / "report.json").read_text())["table"]}
    # the calibration is given: the camera's quantities are fixed (sigma 0), shown as such
    assert rows["f_px"]["sigma"] == 0.0 and rows["tilt_deg"]["sigma"] == 0.0
    assert "(fixed)" in (tmp_path / "report" / "report.html").read_text()


def test_summary_line_and_verbose_stages(seq, tmp_path, capsys):
    code, err = run([seq / "tracks.csv", "--out", tmp_path / "s", "--calibration", seq / "truth.json",
                     "--verbose"], capsys)
    assert code == EXIT_OK
    lines = [ln for ln in err.splitlines() if ln.startswith("turntable-scan:")]
    assert lines[0].startswith("turntable-scan: stage 0:")
    assert "points over 8 frames" in lines[-1] and "RMS" in lines[-1]


def test_without_calibration_the_camera_is_estimated_from_the_guess(seq, tmp_path, capsys):
    out = tmp_path / "guess"
    code, err = run([seq / "tracks.csv", "--out", out, "--image-size", "640x480", "--quiet",
                     "--truth", seq / "truth.json", "--report", tmp_path / "report"], capsys)
    assert code == EXIT_OK, err
    scan = json.loads((out / "scan.json").read_text())
    assert scan["camera_source"] == "guess" and scan["refine_camera"]
    # 8 frames of 4 deg on a 90 px sphere pin f only loosely; the shape is still within a few %
    assert scan["err3d"]["similarity"] < 5.0
    # the estimated camera has standard deviations, and the report's table shows them as value ± sigma
    assert scan["sigma"]["f_px"] > 0 and scan["sigma"]["tilt_deg"] > 0
    rows = {r["name"]: r for r in json.loads((tmp_path / "report" / "report.json").read_text())["table"]}
    assert rows["tilt_deg"]["sigma"] == scan["sigma"]["tilt_deg"]
    html = (tmp_path / "report" / "report.html").read_text()
    assert re.search(r"<td>tilt_deg</td><td>deg</td><td class=\"num\">[0-9.]+ ± [0-9.]+</td>", html)


@pytest.mark.parametrize("content,needle", [
    ("frame,point,u,v\n0,0,1,2\n", "track"),                 # wrong columns
    ("frame,track,u,v\n0,0,nan,2\n", "not finite"),          # NaN
    ("frame,track,u,v\n", "no tracks"),                      # no tracks
    ("frame,track,u,v\n0,0,1,2\n1,0,3,4\n0,1,5,6\n1,1,7,9\n", "three frames"),
])
def test_bad_track_files_give_one_line_and_status_2(tmp_path, capsys, content, needle):
    (tmp_path / "in").mkdir()
    path = tmp_path / "in" / "tracks.csv"
    path.write_text(content)
    code, err = run([path, "--out", tmp_path / "o", "--image-size", "640x480"], capsys)
    assert code == EXIT_BAD_INPUT
    assert len(err.strip().splitlines()) == 1 and needle in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_no_parallax_is_not_usable_status_3(tmp_path, capsys):
    rows = [f"{f},{t},{100 + 10 * t},{200}" for f in range(4) for t in range(6)]
    (tmp_path / "in").mkdir()
    path = tmp_path / "in" / "tracks.csv"
    path.write_text("frame,track,u,v\n" + "\n".join(rows) + "\n")
    code, err = run([path, "--out", tmp_path / "o", "--image-size", "640x480"], capsys)
    assert code == EXIT_NOT_USABLE and "parallax" in err and len(err.strip().splitlines()) == 1


def test_camera_requirements_and_paths(seq, tmp_path, capsys):
    code, err = run([seq / "tracks.csv", "--out", tmp_path / "o"], capsys)
    assert code == EXIT_BAD_INPUT and "--image-size" in err
    code, err = run([seq / "tracks.csv", "--out", tmp_path / "o", "--image-size", "640x480",
                     "--mode", "free"], capsys)
    assert code == EXIT_BAD_INPUT and "--calibration" in err
    code, err = run([tmp_path / "missing.csv", "--out", tmp_path / "o", "--image-size", "64x48"], capsys)
    assert code == EXIT_BAD_INPUT and "neither" in err
    code, err = run([seq / "tracks.csv", "--out", seq, "--image-size", "640x480"], capsys)
    assert code == EXIT_BAD_INPUT and "input folder" in err
    code, err = run([seq / "tracks.csv", "--out", tmp_path / "o", "--image-size", "64x48"], capsys)
    assert code == EXIT_BAD_INPUT and "outside" in err                      # wrong frame size
    code, err = run([seq / "tracks.csv", "--out", tmp_path / "o", "--image-size", "64by48"], capsys)
    assert code == EXIT_BAD_INPUT and "WxH" in err


def test_help_and_console_script_exit_status(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "exit status" in out and "--calibration" in out
    # the installed entry point: a usage error is one line and status 2 (one subprocess: ~9 s of
    # imports on the loaded test machine)
    proc = subprocess.run([sys.executable, "-m", "reconstruct.scan.cli"], capture_output=True, text=True)
    assert proc.returncode == EXIT_BAD_INPUT and len(proc.stderr.strip().splitlines()) == 1


def test_images_are_tracked_and_reconstructed(tmp_path, capsys):
    seq = tmp_path / "img"
    assert sim_main(["object", "--preset", "textured-cube", "--frames", "6", "--out", str(seq),
                     "--seed", "1", "--quiet"]) == 0
    out = tmp_path / "scan"
    code, err = run([seq, "--out", out, "--calibration", seq / "truth.json", "--quiet",
                     "--truth", seq / "truth.json"], capsys)
    assert code == EXIT_OK, err
    assert (out / "tracks.csv").read_text().startswith("frame,track,u,v")
    images = (out / "images.txt").read_text()
    assert "frame_000.png" in images                          # COLMAP names are the image files
    scan = json.loads((out / "scan.json").read_text())
    # KLT on the rendered cube: the 5-deg steps come back to a few tenths of a degree
    np.testing.assert_allclose(np.diff(scan["angles_deg"]), 5.0, atol=0.5)
    # the 3D error is measured on the tracks that follow a true blob (matched in the images)
    # --truth given and the tracks follow true blobs: the error must be there (measured 1.29 on the
    # 100-unit cube; 2.5 allows the tracker's seeded sub-pixel jitter twice over)
    assert scan["err3d"]["similarity"] < 2.5
    for out in (seq, seq / "scan"):                 # never into the input folder
        code, err = run([seq, "--out", out, "--calibration", seq / "truth.json"], capsys)
        assert code == EXIT_BAD_INPUT and "images folder" in err


# -- --init and --segments ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    """The full-visibility sphere preset (every track in every frame), zero noise."""
    out = tmp_path_factory.mktemp("sphere") / "sph"
    assert sim_main(["object", "--preset", "szeliski93-sphere", "--out", str(out), "--tracks-only",
                     "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def cube(tmp_path_factory):
    """The cube-lines preset: segments.csv, and truth.json doubling as calib.json."""
    out = tmp_path_factory.mktemp("cube") / "cube"
    assert sim_main(["lines", "--preset", "szeliski93-cube-lines", "--out", str(out), "--tracks-only",
                     "--quiet"]) == 0
    return out


def scan_points(out):
    scan = json.loads((out / "scan.json").read_text())
    return np.array([p["xyz"] for p in sorted(scan["points"], key=lambda p: p["track"])])


def test_init_tomasi_kanade_reaches_the_structure_of_the_flat_start(sphere, tmp_path, capsys):
    from reconstruct.geometry.align import align_similarity
    common = [sphere / "tracks.csv", "--calibration", sphere / "truth.json", "--quiet"]
    assert run(common + ["--out", tmp_path / "plane"], capsys) == (EXIT_OK, "")
    assert run(common + ["--out", tmp_path / "tk", "--init", "tomasi-kanade"], capsys) == (EXIT_OK, "")
    # zero noise: both reach the exact structure (sphere of diameter 100) up to the 6-decimal
    # track file and LM's stopping tolerances, ~1e-5
    assert align_similarity(scan_points(tmp_path / "tk"), scan_points(tmp_path / "plane")).rms < 1e-3


def test_init_oliensis_refuses_a_turntable(sphere, tmp_path, capsys):
    out = tmp_path / "ol"
    code, err = run([sphere / "tracks.csv", "--out", out, "--calibration", sphere / "truth.json",
                     "--init", "oliensis", "--quiet"], capsys)
    # a turntable's camera centres are coplanar, which defeats Oliensis-Werman (docs/initialisers.md):
    # on this input the only right answer is "not usable", saying why, and no output
    assert code == EXIT_NOT_USABLE, err
    assert len(err.splitlines()) == 1 and "--init oliensis" in err and "coplanar" in err
    assert not out.exists()


def test_init_with_incomplete_tracks_is_bad_input(sphere, tmp_path, capsys):
    lines = (sphere / "tracks.csv").read_text().splitlines()
    holed = tmp_path / "holed.csv"
    holed.write_text("\n".join(lines[:5] + lines[6:]) + "\n")     # one observation missing
    code, err = run([holed, "--out", tmp_path / "s", "--calibration", sphere / "truth.json",
                     "--init", "oliensis", "--quiet"], capsys)
    assert code == EXIT_BAD_INPUT and len(err.splitlines()) == 1 and "incomplete" in err


def test_init_tomasi_kanade_takes_partial_tracks_but_not_too_sparse_ones(sphere, tmp_path, capsys):
    lines = (sphere / "tracks.csv").read_text().splitlines()
    header, rows = lines[0], [r.split(",") for r in lines[1:]]
    (tmp_path / "in").mkdir()                                    # outputs may not go beside inputs
    holed = tmp_path / "in" / "holed.csv"
    holed.write_text("\n".join([header] + [",".join(r) for r in rows[1:]]) + "\n")  # one missing
    code, err = run([holed, "--out", tmp_path / "s", "--calibration", sphere / "truth.json",
                     "--init", "tomasi-kanade", "--quiet"], capsys)
    assert code == EXIT_OK, err
    # frame 0 keeps 3 tracks: fewer than the 4 an affine camera needs
    sparse = tmp_path / "in" / "sparse.csv"
    keep = [r for r in rows if r[0] != "0" or int(r[1]) < 3]
    sparse.write_text("\n".join([header] + [",".join(r) for r in keep]) + "\n")
    code, err = run([sparse, "--out", tmp_path / "t", "--calibration", sphere / "truth.json",
                     "--init", "tomasi-kanade", "--quiet"], capsys)
    assert code == EXIT_BAD_INPUT and len(err.splitlines()) == 1 and "4 tracks in every frame" in err


def test_segments_write_scan_json_and_a_ply_with_edges(cube, tmp_path, capsys):
    out = tmp_path / "lines"
    code, err = run(["--segments", cube / "segments.csv", "--out", out, "--calibration",
                     cube / "truth.json", "--truth", cube / "truth.json", "--quiet"], capsys)
    assert code == EXIT_OK and err == ""
    assert {p.name for p in out.iterdir()} == {"scan.json", "points.ply"}
    scan = json.loads((out / "scan.json").read_text())
    assert len(scan["segments"]) == 15 and scan["usable"]
    # zero noise: the endpoints sit on their observed lines up to the 6-decimal segment file
    assert scan["perp_rms_px"] < 1e-4
    assert scan["history"][-1]["err3d_lines"] < 1e-3      # exact lines of a cube of side 100
    ply = (out / "points.ply").read_text()
    assert "element vertex 30" in ply and "element edge 15" in ply


def test_segments_report_draws_the_segments(cube, tmp_path, capsys):
    out, rep = tmp_path / "lines", tmp_path / "report"
    code, err = run(["--segments", cube / "segments.csv", "--out", out, "--calibration",
                     cube / "truth.json", "--truth", cube / "truth.json", "--report", rep, "--quiet"],
                    capsys)
    assert code == EXIT_OK and err == ""
    report = json.loads((rep / "report.json").read_text())
    figures = {f["id"]: f["data"] for f in report["figures"]}
    assert {"scan_side", "scan_segments", "scan_segment_residuals", "scan_convergence",
            "scan_angles"} <= set(figures) and "scan_tracks" not in figures
    # scan.json's rms_px is the report's own image RMS (perpendicular for endpoints): no note
    assert report["notes"] == []
    # zero noise: the reprojected endpoints lie on their observed lines (6-decimal segment file)
    assert figures["scan_segment_residuals"]["overall_rms_px"] < 1e-4
    # the true angles (4 deg steps) are recovered exactly up to the common offset
    assert figures["scan_angles"]["rms_deg"] < 1e-4


def test_segments_from_quan_kanade(cube, tmp_path, capsys):
    out = tmp_path / "qk"
    code, err = run(["--segments", cube / "segments.csv", "--out", out, "--calibration",
                     cube / "truth.json", "--truth", cube / "truth.json", "--init", "quan-kanade",
                     "--quiet"], capsys)
    assert code == EXIT_OK, err
    assert json.loads((out / "scan.json").read_text())["history"][-1]["err3d_lines"] < 1e-3


@pytest.mark.parametrize("extra, says", [
    (["--refine-camera"], "--refine-camera"),
    (["--init", "tomasi-kanade"], "tomasi-kanade"),
    (["TRACKS", "--init", "oliensis"], "segments alone"),
    (["--no-calibration"], "needs --calibration"),
])
def test_bad_segment_combinations_are_one_line_exit_2(cube, sphere, tmp_path, capsys, extra, says):
    argv = ["--segments", cube / "segments.csv", "--out", tmp_path / "s", "--quiet"]
    if "--no-calibration" not in extra:
        argv += ["--calibration", cube / "truth.json"]
    subs = {"TRACKS": sphere / "tracks.csv"}
    argv += [subs.get(a, a) for a in extra if a != "--no-calibration"]
    code, err = run(argv, capsys)
    assert code == EXIT_BAD_INPUT and len(err.splitlines()) == 1 and says in err, err
    assert not (tmp_path / "s").exists()


def test_quan_kanade_without_segments_and_no_input_are_bad_input(sphere, tmp_path, capsys):
    code, err = run([sphere / "tracks.csv", "--out", tmp_path / "s", "--calibration",
                     sphere / "truth.json", "--init", "quan-kanade"], capsys)
    assert code == EXIT_BAD_INPUT and len(err.splitlines()) == 1 and "--segments" in err
    code, err = run(["--out", tmp_path / "s"], capsys)
    assert code == EXIT_BAD_INPUT and len(err.splitlines()) == 1 and "INPUT" in err


def test_a_singular_solve_is_not_usable_not_bad_input(tmp_path, capsys):
    """numpy's LinAlgError is a ValueError subclass; a singular system met while solving (here 20
    still background tracks kept in with --keep-background on 60 sphere blobs, 18 frames of 10 deg:
    the bg engineer's case) means the data do not determine the result: exit 3, one line, not the
    exit 2 of bad input it used to give."""
    seq = tmp_path / "seq"
    assert sim_main(["object", "--preset", "textured-sphere", "--frames", "18", "--step", "10",
                     "--points", "60", "--background", "20", "--noise", "0.3", "--seed", "1",
                     "--tracks-only", "--out", str(seq), "--quiet"]) == 0
    code, err = run([seq / "tracks.csv", "--out", tmp_path / "o", "--calibration",
                     seq / "truth.json", "--sigma", "0.3", "--keep-background", "--quiet"], capsys)
    assert code == EXIT_NOT_USABLE, err
    assert err.count("\n") == 1 and "singular system" in err and "Traceback" not in err
