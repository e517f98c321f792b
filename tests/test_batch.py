"""``--batch`` on dask.distributed (issue 17, item 4): a real 2-worker LocalCluster runs three small
simulated sequences, one of them bad; the bad one is reported, the other two are done.

turntable-scan: a manifest CSV (header input,calibration,out, one calibration empty), the command's
own LocalCluster (``--workers 2``). calibrate-camera: a folder of sequence folders, on a cluster the
test starts (``--scheduler ADDRESS``). Each run is a few seconds (8-frame tracks of the paper's
sphere; 3 frames of a 320x240 grid).
"""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest

pytest.importorskip("dask.distributed", reason="--batch needs dask.distributed (pip install 'dask[distributed]')")

from dask.distributed import LocalCluster  # noqa: E402

from calib.cli import main as calib_main  # noqa: E402
from reconstruct.output.batch import read_manifest, strip_options  # noqa: E402
from reconstruct.scan.cli import main as scan_main  # noqa: E402
from turntable_sim.cli import main as sim_main  # noqa: E402


def _summary(folder):
    with open(folder / "summary.csv", newline="") as f:
        return {row["name"]: row for row in csv.DictReader(f)}


def test_scan_batch_on_a_local_cluster(tmp_path, capsys):
    for seed in (1, 2):
        assert sim_main(["object", "--out", str(tmp_path / f"seq{seed}"), "--tracks-only", "--step", "4",
                         "--noise", "0.3", "--seed", str(seed), "--quiet"]) == 0
    (tmp_path / "bad").mkdir()  # tracks of two frames: too few for a scan (exit 2)
    lines = (tmp_path / "seq1" / "tracks.csv").read_text().splitlines()
    (tmp_path / "bad" / "tracks.csv").write_text(
        "\n".join(l for l in lines if l.split(",")[0] in ("frame", "0", "1")) + "\n")
    (tmp_path / "m.csv").write_text("input,calibration,out\n"
                                    "seq1/tracks.csv,seq1/truth.json,scans/one\n"
                                    "bad/tracks.csv,seq1/truth.json,scans/bad\n"
                                    "seq2/tracks.csv,,scans/two\n")
    code = scan_main(["--batch", tmp_path / "m.csv", "--out", tmp_path / "summary", "--workers", "2",
                      "--image-size", "640x480"])
    err = capsys.readouterr().err
    assert code == 3, err                       # one run failed, so the batch is not all done
    assert err.splitlines()[-1].startswith("turntable-scan: error: 1 of 3 runs failed (scans/bad)"), err
    rows = _summary(tmp_path / "summary")
    assert [rows[n]["verdict"] for n in ("scans/one", "scans/bad", "scans/two")] == ["done", "bad input", "done"]
    assert "three frames" in rows["scans/bad"]["message"]
    assert not (tmp_path / "scans" / "bad" / "scan.json").exists()
    for name in ("one", "two"):
        scan = json.loads((tmp_path / "scans" / name / "scan.json").read_text())
        assert scan["usable"] and rows[f"scans/{name}"]["n_points"] == str(scan["n_points"]) == "96"
    assert rows["scans/one"]["f_px"] == "900"    # the calibration's camera, kept
    assert rows["scans/two"]["f_px"] != "900"    # no calibration: estimated from the default guess
    page = (tmp_path / "summary" / "summary.html").read_text()
    assert "2 of 3 done" in page and "bad input" in page and (tmp_path / "scans" / "one").as_uri() in page


def test_calibration_batch_on_a_running_scheduler(tmp_path, capsys):
    shelf = tmp_path / "shelf"
    shelf.mkdir()
    for name in ("cam_a", "cam_b"):
        assert sim_main(["grid", "--out", str(shelf / name), "--frames", "3", "--f", "240", "--image-size",
                         "320x240", "--distance", "300mm", "--tilt", "135", "--step", "10", "--image-noise",
                         "0.5", "--quiet"]) == 0
        (shelf / name / "truth.json").unlink()
        (shelf / name / "tracks.csv").unlink()
    (shelf / "cam_blank").mkdir()  # no grid in any image: exit 2
    for j in range(3):
        cv2.imwrite(str(shelf / "cam_blank" / f"frame_{j:03d}.png"), np.full((240, 320), 200, np.uint8))
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        code = calib_main(["--batch", shelf, "--grid", "7x7", "--pitch", "19mm", "--out", tmp_path / "calibs",
                           "--scheduler", cluster.scheduler_address, "--opencv-yaml", "camera.yaml",
                           "--quiet"])
    err = capsys.readouterr().err
    assert code == 3 and err.count("\n") == 1 and "1 of 3 runs failed (cam_blank)" in err, err
    rows = _summary(tmp_path / "calibs")
    assert {n: r["verdict"] for n, r in rows.items()} == {"cam_a": "done", "cam_b": "done",
                                                          "cam_blank": "bad input"}
    for name in ("cam_a", "cam_b"):
        calib = json.loads((tmp_path / "calibs" / name / "calib.json").read_text())
        # 3 frames of a 0.5-grey-level-noise grid: f within 2 % of the 240 px truth (sigma ~0.5 %)
        assert abs(calib["f_px"] - 240.0) < 0.02 * 240.0
        assert (tmp_path / "calibs" / name / "camera.yaml").is_file()
    assert not (tmp_path / "calibs" / "cam_blank" / "calib.json").exists()


def test_manifest_refusals(tmp_path):
    (tmp_path / "a").mkdir()
    bad_header = tmp_path / "h.csv"
    bad_header.write_text("input,out,calibration\na,b,\n")
    with pytest.raises(ValueError, match="header input,calibration,out"):
        read_manifest(bad_header, tmp_path / "o", "turntable-scan")
    twice = tmp_path / "t.csv"
    twice.write_text("input,calibration,out\na,,o\na,,o\n")
    with pytest.raises(ValueError, match="same out folder"):
        read_manifest(twice, tmp_path / "o", "turntable-scan")
    inside = tmp_path / "i.csv"
    inside.write_text("input,calibration,out\na,,a/scan\n")
    with pytest.raises(ValueError, match="into the input"):
        read_manifest(inside, tmp_path / "o", "turntable-scan")
    empty = tmp_path / "e.csv"
    empty.write_text("input,calibration,out\n")
    with pytest.raises(ValueError, match="no runs"):
        read_manifest(empty, tmp_path / "o", "turntable-scan")


def test_a_batch_forwards_the_options_of_its_runs():
    argv = ["--batch", "m.csv", "--out=o", "--mode", "free", "--report", "r", "--quiet", "--workers", "2", "--loss",
            "huber"]
    assert strip_options(argv, {"--batch": True, "--out": True, "--report": True, "--quiet": False,
                                "--workers": True}) == ["--mode", "free", "--loss", "huber"]
