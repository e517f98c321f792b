"""Bad input to every command, table-driven (issue 9).

Each row runs one command in a subprocess (``sys.executable -m <module>``, as a user would) on a
freshly copied input folder and checks the house rules:

* the exit status is the documented one (``calibrate-camera``: 2 bad input, 3 not usable, 1 a file
  could not be written; ``turntable-sim``: 2 bad options or impossible rig, 1 file system error;
  ``turntable-scan``: as its ``--help`` epilog says),
* stderr is exactly one line, starts with the command's name, names the problem and holds no
  ``Traceback``,
* no output is left behind (not even a temporary file) in the output folder or the input folder,
* every input file keeps its bytes and its modification time, and no file is added to or removed
  from the input folder.

The rows are the issue's list: empty folder, unreadable image, zero-byte file, wrong image sizes
within one sequence, ``--grid 0x7``, ``--pitch -1mm``, unknown units, tracks files with missing or
extra columns, NaN/inf, duplicated (frame, track) rows, a calibration file from another camera size,
an output path inside the input folder or not writable; plus the neighbours found while writing them.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
import subprocess
import sys
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from turntable_sim.presets import simulate

ROOT = Path(__file__).resolve().parents[1]

MODULES = {"calibrate-camera": "calib.cli", "turntable-sim": "turntable_sim.cli",
           "turntable-scan": "reconstruct.scan.cli"}

#: a small wide-angle rig (the one of test_calib_cli.py): 320x240, grid ~150 px across, dots ~12 px,
#: so the one good calibration run of the table takes a few seconds
RIG = dict(f_px=240.0, image_size=(320, 240), distance=300.0, tilt_deg=135.0, step_deg=10.0,
           image_noise=0.5)
GRID = ("--grid", "7x7", "--pitch", "19mm")


# -- the inputs ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """Three rendered 320x240 grid frames, their tracks.csv and truth.json, in one folder."""
    d = tmp_path_factory.mktemp("grid_seq")
    sim = simulate("grid", "szeliski93-calib", frames=3, **RIG)
    for j, im in enumerate(sim.images):
        cv2.imwrite(str(d / f"frame_{j:03d}.png"), im)
    (d / "truth.json").write_text(json.dumps(sim.truth))
    return d


def _images_only(src: Path, dst: Path) -> None:
    dst.mkdir()
    for p in sorted(src.glob("frame_*.png")):
        shutil.copy2(p, dst / p.name)


def setup_images(src, d):
    _images_only(src.grid, d / "in")


def setup_empty(src, d):
    (d / "in").mkdir()


def setup_no_images(src, d):
    (d / "in").mkdir()
    (d / "in" / "notes.txt").write_text("no images here\n")


def setup_zero_byte(src, d):
    _images_only(src.grid, d / "in")
    (d / "in" / "frame_001.png").write_bytes(b"")


def setup_unreadable(src, d):
    _images_only(src.grid, d / "in")
    (d / "in" / "frame_001.png").write_bytes(b"\x89PNG\r\n\x1a\n but truncated garbage")


def setup_sizes_differ(src, d):
    _images_only(src.grid, d / "in")
    im = cv2.imread(str(d / "in" / "frame_001.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(d / "in" / "frame_001.png"), im[:200, :300])


def setup_too_large(src, d):
    """frame_001.png replaced by a valid PNG whose header states 60000 x 60000 pixels (3.6e9, above
    OpenCV's 2^30 limit), with one small zlib stream of data."""
    _images_only(src.grid, d / "in")
    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
    header = chunk(b"IHDR", struct.pack(">IIBBBBB", 60000, 60000, 8, 0, 0, 0, 0))
    png = b"\x89PNG\r\n\x1a\n" + header + chunk(b"IDAT", zlib.compress(b"\0" * 100)) + chunk(b"IEND", b"")
    (d / "in" / "frame_001.png").write_bytes(png)


def setup_truncated_png(src, d):
    """frame_001.png cut at half its bytes: a whole header, half the data, no IEND."""
    _images_only(src.grid, d / "in")
    data = (d / "in" / "frame_001.png").read_bytes()
    (d / "in" / "frame_001.png").write_bytes(data[:len(data) // 2])


def setup_truncated_jpeg(src, d):
    """frame_001 as a JPEG cut at half its bytes (libjpeg would fill in the missing rows)."""
    _images_only(src.grid, d / "in")
    im = cv2.imread(str(d / "in" / "frame_001.png"), cv2.IMREAD_UNCHANGED)
    (d / "in" / "frame_001.png").unlink()
    ok, data = cv2.imencode(".jpg", im)
    (d / "in" / "frame_001.jpg").write_bytes(data.tobytes()[:data.size // 2])


def setup_blank(src, d):
    (d / "in").mkdir()
    for j in range(3):
        cv2.imwrite(str(d / "in" / f"frame_{j:03d}.png"), np.full((240, 320), 200, np.uint8))


def setup_truth_not_json(src, d):
    _images_only(src.grid, d / "in")
    (d / "truth.json").write_text("{not json")


def setup_out_is_file(src, d):
    (d / "out").mkdir(exist_ok=True)
    (d / "out" / "taken").write_text("a file, not a folder\n")


def setup_out_not_empty(src, d):
    (d / "out").mkdir(exist_ok=True)
    (d / "out" / "seq").mkdir()
    (d / "out" / "seq" / "keep.txt").write_text("someone's file\n")


def setup_manifest(text, then=None):
    """A ``--batch`` manifest ``d/m.csv`` holding ``text``, beside the scan input (or ``then``'s)."""
    def setup(src, d):
        (then or tracks_edit())(src, d)
        (d / "m.csv").write_text(text)
    return setup


@pytest.fixture(scope="module")
def object_scan(tmp_path_factory):
    """A small turntable scan input: tracks.csv of 8 frames of the paper's sphere (0.3 px noise,
    4 degrees apart) and a calib.json of its true 640x480 camera."""
    d = tmp_path_factory.mktemp("object_seq")
    sim = simulate("object", "szeliski93-sphere", tracks_only=True, frames=8, step_deg=4.0, noise=0.3)
    rows = ["frame,track,u,v"] + [f"{int(f)},{int(t)},{float(u)!r},{float(v)!r}" for f, t, u, v in sim.tracks]
    (d / "tracks.csv").write_text("\n".join(rows) + "\n")
    t = sim.truth
    (d / "calib.json").write_text(json.dumps({k: t[k] for k in ("K", "q_cam_table", "t", "image_size", "dist")}))
    (d / "truth.json").write_text(json.dumps(t))
    return d


def _tracks(src, d, edit=None):
    """Copy the scan input into ``d/in``; ``edit(lines) -> lines`` changes the tracks.csv text."""
    (d / "in").mkdir()
    lines = (src.object / "tracks.csv").read_text().splitlines()
    (d / "in" / "tracks.csv").write_text("\n".join(edit(lines) if edit else lines) + "\n")
    shutil.copy2(src.object / "calib.json", d / "calib.json")


def tracks_edit(edit=None):
    return lambda src, d: _tracks(src, d, edit)


def calib_edit(change):
    """Scan input with calib.json changed by ``change(dict)``."""
    def setup(src, d):
        _tracks(src, d)
        calib = json.loads((d / "calib.json").read_text())
        change(calib)
        (d / "calib.json").write_text(json.dumps(calib))
    return setup


def setup_scan_images_other_size_calib(src, d):
    """The 320x240 grid frames with the object's 640x480 calibration."""
    _images_only(src.grid, d / "in")
    shutil.copy2(src.object / "calib.json", d / "calib.json")


def setup_still_tracks(src, d):
    """Every track at one pixel in every frame: no parallax."""
    _tracks(src, d, lambda lines: [lines[0]] + [",".join(l.split(",")[:2] + ["100.5", "200.25"])
                                          for l in lines[1:]])


def setup_tracks_latin1(src, d):
    """A tracks.csv with a Latin-1 byte (0xe9) in a row."""
    _tracks(src, d)
    with open(d / "in" / "tracks.csv", "ab") as f:
        f.write(b"7,\xe9,1.0,2.0\n")


def _set_field(lines, row, col, text):
    fields = lines[row].split(",")
    fields[col] = text
    return lines[:row] + [",".join(fields)] + lines[row + 1:]


# -- the table ----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Case:
    """One bad-input row.

    ``argv`` may use ``{in}`` (the input folder ``d/in``), ``{d}`` (the case folder) and ``{out}``
    (the output folder ``d/out``, created empty). ``setup(sequence, d)`` builds the inputs. Files
    under ``d/out`` present after ``setup`` are inputs too (they must survive unchanged); any other
    file there afterwards is a leftover output.
    """

    id: str
    command: str
    argv: tuple
    code: int
    says: str
    setup: object = None
    xfail: str = field(default="")


def calib_case(id, argv, code, says, setup=setup_images, xfail=""):
    return Case(id, "calibrate-camera", tuple(argv), code, says, setup, xfail)


def sim_case(id, argv, code, says, setup=None, xfail=""):
    return Case(id, "turntable-sim", tuple(argv), code, says, setup, xfail)


def scan_case(id, argv, code, says, setup, xfail=""):
    return Case(id, "turntable-scan", tuple(argv), code, says, setup, xfail)


OUT = ("--out", "{out}/calib.json")
SCAN_OUT = ("--out", "{out}/scan")
CALIB = ("--calibration", "{d}/calib.json")

CASES = [
    # calibrate-camera: the image folder
    calib_case("calib-empty-folder", ("{in}", *GRID, *OUT), 2, "no images", setup_empty),
    calib_case("calib-folder-without-images", ("{in}", *GRID, *OUT), 2, "no images", setup_no_images),
    calib_case("calib-missing-folder", ("{d}/nowhere", *GRID, *OUT), 2, "not a directory", None),
    calib_case("calib-zero-byte-image", ("{in}", *GRID, *OUT), 2, "is empty", setup_zero_byte),
    calib_case("calib-unreadable-image", ("{in}", *GRID, *OUT), 2, "cannot be read", setup_unreadable),
    calib_case("calib-image-sizes-differ", ("{in}", *GRID, *OUT), 2, "one size", setup_sizes_differ),
    calib_case("calib-image-too-large", ("{in}", *GRID, *OUT), 2, "frame_001.png is too large: 60000x60000",
               setup_too_large),
    calib_case("calib-image-png-truncated", ("{in}", *GRID, *OUT), 2, "frame_001.png is truncated",
               setup_truncated_png),
    calib_case("calib-image-jpeg-truncated", ("{in}", *GRID, *OUT), 2, "frame_001.jpg is truncated",
               setup_truncated_jpeg),
    calib_case("calib-no-grid-in-images", ("{in}", *GRID, *OUT), 2, "grid was found in 0 of 3", setup_blank),
    # calibrate-camera: the options
    calib_case("calib-grid-0x7", ("{in}", "--grid", "0x7", "--pitch", "19mm", *OUT), 2, "at least 2 rows"),
    calib_case("calib-grid-malformed", ("{in}", "--grid", "7", "--pitch", "19mm", *OUT), 2, "ROWSxCOLS"),
    calib_case("calib-pitch-negative", ("{in}", "--grid", "7x7", "--pitch=-1mm", *OUT), 2, "> 0"),
    # argparse alone reads a separate "-1mm" as an option; the command attaches it to --pitch
    calib_case("calib-pitch-negative-spaced", ("{in}", "--grid", "7x7", "--pitch", "-1mm", *OUT), 2,
               "argument --pitch: length must be > 0"),
    calib_case("calib-dot-diameter-negative-spaced", ("{in}", *GRID, "--dot-diameter", "-3mm", *OUT),
               2, "argument --dot-diameter: length must be > 0"),
    calib_case("calib-pitch-zero", ("{in}", "--grid", "7x7", "--pitch", "0mm", *OUT), 2, "> 0"),
    calib_case("calib-pitch-unknown-unit", ("{in}", "--grid", "7x7", "--pitch", "19furlong", *OUT), 2,
               "unknown length unit"),
    calib_case("calib-pitch-pixels", ("{in}", "--grid", "7x7", "--pitch", "19px", *OUT), 2,
               "unknown length unit"),
    calib_case("calib-pitch-nan", ("{in}", "--grid", "7x7", "--pitch", "nanmm", *OUT), 2, "--pitch"),
    calib_case("calib-dot-diameter-too-big", ("{in}", *GRID, "--dot-diameter", "20mm", *OUT), 2,
               "dots would touch"),
    calib_case("calib-f-init-nan", ("{in}", *GRID, "--f-init", "nan", *OUT), 2, "--f-init"),
    calib_case("calib-f-init-inf", ("{in}", *GRID, "--f-init", "inf", *OUT), 2, "--f-init"),
    calib_case("calib-min-frames-zero", ("{in}", *GRID, "--min-frames", "0", *OUT), 2,
               "argument --min-frames: expected a whole number >= 1"),
    calib_case("calib-dot-radius-reversed", ("{in}", *GRID, "--dot-radius-px", "40", "2", *OUT), 2,
               "--dot-radius-px LO HI: the smallest radius comes first"),
    calib_case("calib-estimate-pp-on-turntable", ("{in}", *GRID, "--estimate-pp", *OUT), 2,
               "principal point can be estimated only with free motion"),
    calib_case("calib-loss-unknown", ("{in}", *GRID, "--loss", "l1", *OUT), 2, "invalid choice"),
    calib_case("calib-loss-scale-zero", ("{in}", *GRID, "--loss", "cauchy", "--loss-scale", "0", *OUT),
               2, "argument --loss-scale: expected a number > 0"),
    calib_case("calib-unknown-option", ("{in}", *GRID, *OUT, "--fast"), 2, "unrecognized arguments"),
    calib_case("calib-missing-grid", ("{in}", "--pitch", "19mm", *OUT), 2, "--grid"),
    calib_case("calib-truth-not-json", ("{in}", *GRID, *OUT, "--truth", "{d}/truth.json"), 2,
               "not a readable json", setup_truth_not_json),
    # calibrate-camera --batch: refused before any cluster starts
    calib_case("calib-batch-with-images", ("{in}", "--batch", "{d}", *GRID, "--out", "{out}/calibs"), 2,
               "give no INPUT"),
    calib_case("calib-batch-calibration-column", ("--batch", "{d}/m.csv", *GRID, "--out", "{out}/calibs"), 2,
               "takes no calibration", setup_manifest("input,calibration,out\nin,calib.json,calibs/a\n",
                                                      setup_images)),
    calib_case("calib-batch-folder-without-sequences", ("--batch", "{in}", *GRID, "--out", "{out}/calibs"), 2,
               "lists no runs"),
    calib_case("calib-without-images", (*GRID, *OUT), 2, "IMAGES_DIR and --out FILE are needed"),
    calib_case("calib-batch-without-out", ("--batch", "{in}", *GRID), 2, "--batch needs --out DIR"),
    # calibrate-camera: the outputs
    calib_case("calib-out-inside-input-folder", ("{in}", *GRID, "--out", "{in}/calib.json"), 2,
               "input folder"),
    calib_case("calib-out-overwrites-input", ("{in}", *GRID, "--out", "{in}/frame_000.png"), 2,
               "input file"),
    calib_case("calib-out-is-a-folder", ("{in}", *GRID, "--out", "{out}"), 2, "is a directory"),
    calib_case("calib-out-folder-missing", ("{in}", *GRID, "--out", "{out}/no/calib.json"), 2,
               "does not exist"),
    calib_case("calib-out-under-a-file", ("{in}", *GRID, "--out", "{out}/taken/calib.json"), 2,
               "taken", lambda s, d: (setup_images(s, d), setup_out_is_file(s, d))),
    calib_case("calib-out-not-writable", ("{in}", *GRID, "--out", "/proc/calib.json"), 1, "/proc"),
    calib_case("calib-yaml-same-as-out", ("{in}", *GRID, *OUT, "--opencv-yaml", "{out}/calib.json"), 2,
               "different files"),
    calib_case("calib-report-is-input-folder", ("{in}", *GRID, *OUT, "--report", "{in}"), 2,
               "images folder"),
    calib_case("calib-report-inside-input-folder", ("{in}", *GRID, *OUT, "--report", "{in}/report"), 2,
               "input folder"),
    # turntable-sim: options and rig
    sim_case("sim-frames-zero", ("grid", "--out", "{out}/seq", "--frames", "0", "--tracks-only"), 2,
             "frames"),
    sim_case("sim-grid-0-rows", ("grid", "--out", "{out}/seq", "--grid", "0x7", "--tracks-only"), 2, "rows"),
    sim_case("sim-grid-malformed", ("grid", "--out", "{out}/seq", "--grid", "7", "--tracks-only"), 2,
             "ROWSxCOLS"),
    sim_case("sim-pitch-negative", ("grid", "--out", "{out}/seq", "--pitch", "-1", "--tracks-only"), 2,
             "pitch"),
    sim_case("sim-image-size-zero", ("grid", "--out", "{out}/seq", "--image-size", "0x0"), 2,
             "image"),
    sim_case("sim-image-size-two-numbers", ("grid", "--out", "{out}/seq", "--image-size", "640", "480"),
             2, "WxH"),
    sim_case("sim-pitch-unknown-unit", ("grid", "--out", "{out}/seq", "--pitch", "19furlong",
                                        "--tracks-only"), 2, "unknown length unit"),
    sim_case("sim-pitch-negative-unit", ("grid", "--out", "{out}/seq", "--pitch", "-1mm",
                                         "--tracks-only"), 2, "argument --pitch: length must be > 0"),
    sim_case("sim-distance-nan", ("object", "--out", "{out}/seq", "--distance", "nanmm",
                                  "--tracks-only"), 2, "--distance"),
    sim_case("sim-focal-negative", ("grid", "--out", "{out}/seq", "--f", "-5", "--tracks-only"), 2, "f"),
    sim_case("sim-noise-negative", ("grid", "--out", "{out}/seq", "--noise", "-1", "--tracks-only"), 2,
             "noise"),
    sim_case("sim-noise-nan", ("grid", "--out", "{out}/seq", "--noise", "nan", "--tracks-only"), 2,
             "noise"),
    sim_case("sim-step-inf", ("grid", "--out", "{out}/seq", "--step", "inf", "--tracks-only"), 2, "step"),
    sim_case("sim-start-nan", ("grid", "--out", "{out}/seq", "--start", "nan", "--tracks-only"), 2,
             "start"),
    sim_case("sim-jitter-nan", ("grid", "--out", "{out}/seq", "--jitter", "nan", "--tracks-only"), 2,
             "jitter"),
    sim_case("sim-dt-nan", ("grid", "--out", "{out}/seq", "--motion", "general", "--dt", "nan,0,0",
                            "--tracks-only"), 2, "finite"),
    sim_case("sim-outliers-above-one", ("grid", "--out", "{out}/seq", "--outliers", "2", "--tracks-only"),
             2, "outliers"),
    sim_case("sim-dropout-above-one", ("grid", "--out", "{out}/seq", "--dropout", "1.5", "--tracks-only"),
             2, "dropout"),
    sim_case("sim-angles-not-numbers", ("grid", "--out", "{out}/seq", "--angles", "0,a,5"), 2, "numbers"),
    sim_case("sim-camera-below-table", ("grid", "--out", "{out}/seq", "--tilt", "45", "--tracks-only"), 2,
             "camera"),
    sim_case("sim-unknown-scene", ("teapot", "--out", "{out}/seq"), 2, "invalid choice"),
    sim_case("sim-option-of-other-scene", ("grid", "--out", "{out}/seq", "--shape", "cube"), 2,
             "does not apply"),
    sim_case("sim-out-not-empty", ("grid", "--out", "{out}/seq", "--tracks-only"), 2, "not empty",
             setup_out_not_empty),
    sim_case("sim-out-is-a-file", ("grid", "--out", "{out}/taken", "--tracks-only"), 2,
             "not a directory", setup_out_is_file),
    sim_case("sim-out-under-a-file", ("grid", "--out", "{out}/taken/seq", "--tracks-only"), 1, "taken",
             setup_out_is_file),
    sim_case("sim-out-not-writable", ("grid", "--out", "/proc/turntable_seq", "--tracks-only"), 1,
             "/proc"),
    # turntable-scan: image folders
    scan_case("scan-empty-folder", ("{in}", *SCAN_OUT), 2, "no images", setup_empty),
    scan_case("scan-missing-input", ("{in}/nowhere.csv", *SCAN_OUT), 2, "neither", setup_empty),
    scan_case("scan-zero-byte-image", ("{in}", *SCAN_OUT), 2, "is empty", setup_zero_byte),
    scan_case("scan-unreadable-image", ("{in}", *SCAN_OUT), 2, "cannot be read", setup_unreadable),
    scan_case("scan-image-sizes-differ", ("{in}", *SCAN_OUT), 2, "one size", setup_sizes_differ),
    scan_case("scan-image-too-large", ("{in}", *SCAN_OUT), 2, "frame_001.png is too large: 60000x60000",
              setup_too_large),
    scan_case("scan-image-png-truncated", ("{in}", *SCAN_OUT), 2, "frame_001.png is truncated",
              setup_truncated_png),
    scan_case("scan-image-jpeg-truncated", ("{in}", *SCAN_OUT), 2, "frame_001.jpg is truncated",
              setup_truncated_jpeg),
    scan_case("scan-images-calibration-other-size", ("{in}", *SCAN_OUT, "--calibration", "{d}/calib.json"),
              2, "calibration is for", setup_scan_images_other_size_calib),
    scan_case("scan-images-calibration-other-size-quiet", ("{in}", *SCAN_OUT, "--calibration",
                                                           "{d}/calib.json", "--quiet"),
              2, "calibration is for", setup_scan_images_other_size_calib),
    scan_case("scan-out-is-images-folder", ("{in}", "--out", "{in}"), 2, "input", setup_images),
    scan_case("scan-out-inside-images-folder", ("{in}", "--out", "{in}/scan", "--quiet"), 2,
              "input folder", setup_images),
    # turntable-scan: tracks files
    scan_case("scan-tracks-zero-byte", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "empty",
              lambda src, d: (_tracks(src, d), (d / "in" / "tracks.csv").write_bytes(b""))),
    scan_case("scan-tracks-header-only", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "no tracks",
              tracks_edit(lambda lines: lines[:1])),
    scan_case("scan-tracks-missing-column", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "missing column",
              tracks_edit(lambda lines: [",".join(l.split(",")[:3]) for l in lines])),
    scan_case("scan-tracks-extra-column", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "unexpected column",
              tracks_edit(lambda lines: [lines[0] + ",w"] + [l + ",1" for l in lines[1:]])),
    scan_case("scan-tracks-misspelt-sigma", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "'sigam'",
              tracks_edit(lambda lines: [lines[0] + ",sigam"] + [l + ",0.5" for l in lines[1:]])),
    scan_case("scan-tracks-columns-swapped", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "must be column",
              tracks_edit(lambda lines: ["track,frame,u,v"] + lines[1:])),
    scan_case("scan-tracks-row-short", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "3 fields",
              tracks_edit(lambda lines: lines[:5] + [lines[5].rsplit(",", 1)[0]] + lines[6:])),
    scan_case("scan-tracks-nan", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "not finite",
              tracks_edit(lambda lines: _set_field(lines, 7, 2, "nan"))),
    scan_case("scan-tracks-inf", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "not finite",
              tracks_edit(lambda lines: _set_field(lines, 7, 3, "-inf"))),
    scan_case("scan-tracks-not-a-number", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "not a number",
              tracks_edit(lambda lines: _set_field(lines, 7, 3, "12;5"))),
    scan_case("scan-tracks-duplicate-row", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "occurs twice",
              tracks_edit(lambda lines: lines + [lines[3]])),
    scan_case("scan-tracks-negative-frame", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "negative",
              tracks_edit(lambda lines: _set_field(lines, 2, 0, "-1"))),
    scan_case("scan-tracks-fractional-track", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "not an integer",
              tracks_edit(lambda lines: _set_field(lines, 2, 1, "1.5"))),
    scan_case("scan-tracks-not-utf8", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "utf-8",
              setup_tracks_latin1),
    scan_case("scan-tracks-two-frames", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "three frames",
              tracks_edit(lambda lines: [l for l in lines if l.split(",")[0] in ("frame", "0", "1")])),
    scan_case("scan-tracks-outside-image", ("{in}/tracks.csv", *SCAN_OUT, "--image-size", "100x100"), 2,
              "outside", tracks_edit()),
    scan_case("scan-tracks-no-still-parallax", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 3, "no parallax",
              setup_still_tracks),
    # turntable-scan: options and calibration files
    scan_case("scan-no-image-size", ("{in}/tracks.csv", *SCAN_OUT), 2, "--image-size", tracks_edit()),
    scan_case("scan-image-size-zero", ("{in}/tracks.csv", *SCAN_OUT, "--image-size", "0x480"), 2, "WxH",
              tracks_edit()),
    scan_case("scan-guess-fov-zero", ("{in}/tracks.csv", *SCAN_OUT, "--image-size", "640x480",
                                      "--guess-fov", "0"), 2, "(0, 180)", tracks_edit()),
    scan_case("scan-sigma-negative", ("{in}/tracks.csv", *SCAN_OUT, *CALIB, "--sigma=-1"), 2, "--sigma",
              tracks_edit()),
    scan_case("scan-sigma-nan", ("{in}/tracks.csv", *SCAN_OUT, *CALIB, "--sigma", "nan"), 2, "--sigma",
              tracks_edit()),
    scan_case("scan-free-without-calibration", ("{in}/tracks.csv", *SCAN_OUT, "--image-size", "640x480",
                                                "--mode", "free"), 2, "needs --calibration", tracks_edit()),
    scan_case("scan-calibration-not-json", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "not a readable json",
              lambda src, d: (_tracks(src, d), (d / "calib.json").write_text("K: [1, 2]"))),
    scan_case("scan-calibration-without-K", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "lacks",
              calib_edit(lambda c: c.pop("K"))),
    scan_case("scan-calibration-K-wrong-type", ("{in}/tracks.csv", *SCAN_OUT, *CALIB, "--quiet"), 2, "K",
              calib_edit(lambda c: c.update(K={"fx": 500}))),
    scan_case("scan-calibration-skew", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "skew",
              calib_edit(lambda c: c["K"][0].__setitem__(1, 0.5))),
    scan_case("scan-calibration-other-camera-size", ("{in}/tracks.csv", *SCAN_OUT, *CALIB), 2, "outside",
              calib_edit(lambda c: c.update(image_size=[320, 240]))),
    scan_case("scan-truth-not-json", ("{in}/tracks.csv", *SCAN_OUT, *CALIB, "--truth", "{d}/calib.json"),
              2, "points", tracks_edit()),
    # turntable-scan --batch: refused before any cluster starts
    scan_case("scan-batch-manifest-missing", ("--batch", "{d}/nowhere.csv", *SCAN_OUT), 2,
              "neither a manifest csv nor a folder", tracks_edit()),
    scan_case("scan-batch-manifest-header", ("--batch", "{d}/m.csv", *SCAN_OUT), 2,
              "header input,calibration,out", setup_manifest("input,out\nin/tracks.csv,scans/a\n")),
    scan_case("scan-batch-manifest-short-row", ("--batch", "{d}/m.csv", *SCAN_OUT), 2, "line 2: 2 fields",
              setup_manifest("input,calibration,out\nin/tracks.csv,scans/a\n")),
    scan_case("scan-batch-out-inside-input", ("--batch", "{d}/m.csv", *SCAN_OUT), 2, "into the input",
              setup_manifest("input,calibration,out\nin/tracks.csv,calib.json,in/scan\n")),
    scan_case("scan-batch-with-input", ("{in}/tracks.csv", "--batch", "{d}/m.csv", *SCAN_OUT), 2,
              "give no INPUT", setup_manifest("input,calibration,out\nin/tracks.csv,calib.json,scans/a\n")),
    scan_case("scan-batch-report-path", ("--batch", "{d}/m.csv", *SCAN_OUT, "--report", "{d}/r"), 2,
              "inside each run's out folder",
              setup_manifest("input,calibration,out\nin/tracks.csv,calib.json,scans/a\n")),
    scan_case("scan-scheduler-without-batch", ("{in}/tracks.csv", *SCAN_OUT, *CALIB, "--scheduler",
                                               "tcp://127.0.0.1:1"), 2, "go with --batch", tracks_edit()),
    scan_case("scan-workers-zero", ("--batch", "{d}/m.csv", *SCAN_OUT, "--workers", "0"), 2, ">= 1",
              setup_manifest("input,calibration,out\nin/tracks.csv,calib.json,scans/a\n")),
    # turntable-scan: outputs
    scan_case("scan-out-is-a-file", ("{in}/tracks.csv", "--out", "{in}/tracks.csv", *CALIB), 2,
              "not a folder", tracks_edit()),
    scan_case("scan-out-not-writable", ("{in}/tracks.csv", "--out", "/proc/scan", *CALIB, "--quiet"), 1,
              "/proc", tracks_edit()),
    scan_case("scan-out-is-input-folder", ("{in}/tracks.csv", "--out", "{in}", *CALIB, "--quiet"), 2,
              "input folder", tracks_edit()),
    scan_case("scan-report-inside-input-folder", ("{in}/tracks.csv", *SCAN_OUT, *CALIB, "--quiet",
                                                  "--report", "{in}/report"), 2, "input folder",
              tracks_edit()),
]


# -- the checks ---------------------------------------------------------------------------------------

def snapshot(root: Path) -> dict:
    """``{relative path: (sha1 of the bytes, mtime_ns)}`` of every file under ``root``."""
    if not root.exists():
        return {}
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            out[str(p.relative_to(root))] = (hashlib.sha1(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
    return out


def run_command(command: str, argv: list[str]) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), COLUMNS="100")
    return subprocess.run([sys.executable, "-m", MODULES[command], *argv], capture_output=True,
                          text=True, cwd=ROOT, env=env, timeout=300)


def _params(cases):
    return [pytest.param(c, id=c.id, marks=[pytest.mark.xfail(strict=True, reason=c.xfail)] if c.xfail else [])
            for c in cases]


@dataclass
class Outcome:
    proc: subprocess.CompletedProcess
    before: dict
    after: dict
    seconds: float


@pytest.fixture(scope="module")
def outcomes(sequence, object_scan, tmp_path_factory, request) -> dict:
    """Every selected row run once, all rows concurrently (the commands spend most of their second
    importing numpy, scipy and OpenCV; running them side by side keeps the table within a few seconds
    of a core per row): ``{case id: Outcome}``."""
    src = SimpleNamespace(grid=sequence, object=object_scan)
    # only this table's rows: other modules may parametrize a "case" of their own
    selected = {item.callspec.params["case"].id for item in request.session.items
                if hasattr(item, "callspec") and isinstance(item.callspec.params.get("case"), Case)}
    jobs = {}
    for case in CASES:
        if case.id not in selected:
            continue
        d = tmp_path_factory.mktemp(case.id)
        (d / "out").mkdir()
        if case.setup is not None:
            case.setup(src, d)
        argv = [a.format(**{"in": d / "in", "d": d, "out": d / "out"}) for a in case.argv]
        jobs[case.id] = (d, snapshot(d), argv, case.command)

    def one(item):
        key, (d, before, argv, command) = item
        t0 = time.perf_counter()
        proc = run_command(command, argv)
        return key, Outcome(proc, before, None, time.perf_counter() - t0)

    with ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2)) as pool:
        results = dict(pool.map(one, jobs.items()))
    for key, outcome in results.items():
        outcome.after = snapshot(jobs[key][0])
    return results


@pytest.mark.parametrize("case", _params(CASES))
def test_bad_input_is_refused_cleanly(case, outcomes):
    outcome = outcomes[case.id]
    proc, err = outcome.proc, outcome.proc.stderr
    assert "Traceback" not in err, err
    assert proc.returncode == case.code, f"exit {proc.returncode}, expected {case.code}: {err!r}"
    assert err.count("\n") == 1 and err.endswith("\n"), f"stderr must be one line: {err!r}"
    assert err.startswith(f"{case.command}:"), err
    assert case.says.lower() in err.lower(), f"stderr does not name the problem ({case.says!r}): {err!r}"
    assert proc.stdout == "", proc.stdout
    before, after = outcome.before, outcome.after
    if case.code == 3:      # not usable: scan.json is still written, with usable false (issue 14)
        written = {k: v for k, v in after.items() if k.startswith("out/scan/") and k not in before}
        assert set(written) <= {"out/scan/scan.json"}, sorted(written)
        after = {k: v for k, v in after.items() if k not in written}
    changed = sorted(set(after) ^ set(before)) or [k for k in after if after[k] != before[k]]
    assert after == before, f"files added, removed or changed: {changed}"


def test_the_table_reaches_every_command():
    """Every command of setup.cfg has rows in the table (a new command must bring its rows)."""
    text = (ROOT / "setup.cfg").read_text()
    scripts = [line.split("=")[0].strip() for line in text.split("console_scripts =")[1].splitlines()[1:]
               if "=" in line and ":" in line]
    assert scripts, "no console_scripts found in setup.cfg"
    covered = {c.command for c in CASES}
    assert set(scripts) <= covered, f"commands without bad-input rows: {sorted(set(scripts) - covered)}"


def test_the_fixture_calibrates(sequence, tmp_path):
    """The table's input folder is good: the same command calibrates it (so every refusal above is
    due to the one thing each row breaks)."""
    setup_images(SimpleNamespace(grid=sequence), tmp_path)
    before = snapshot(tmp_path / "in")
    out = tmp_path / "calib.json"
    proc = run_command("calibrate-camera", [str(tmp_path / "in"), *GRID, "--out", str(out), "--quiet"])
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert json.loads(out.read_text())["image_size"] == [320, 240]
    assert snapshot(tmp_path / "in") == before


def test_the_scan_fixture_scans(object_scan, tmp_path):
    """The scan rows' tracks.csv and calib.json are good: the command reconstructs from them."""
    before = snapshot(object_scan)
    out = tmp_path / "scan"
    proc = run_command("turntable-scan", [str(object_scan / "tracks.csv"), "--out", str(out), "--calibration",
                                          str(object_scan / "calib.json"), "--quiet"])
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert json.loads((out / "scan.json").read_text())["usable"] is True
    assert snapshot(object_scan) == before
