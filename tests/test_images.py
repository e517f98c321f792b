"""reconstruct.features.images, the one image reader of calibrate-camera and turntable-scan: the
files it can read correctly are read correctly (16-bit, palette, CMYK), the ones it cannot are
refused naming them (the command rows are in test_bad_input.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from reconstruct.features.images import is_truncated, read_image, read_images, stated_size
from turntable_sim.presets import simulate

ROOT = Path(__file__).resolve().parents[1]


def grey_and_colour(seed=0, shape=(48, 64)):
    """A smooth random grey image and an RGB one whose OpenCV grey is it (to rounding)."""
    rng = np.random.default_rng(seed)
    grey = cv2.GaussianBlur((rng.random(shape) * 255).astype(np.uint8), (5, 5), 1.5)
    rgb = np.dstack([grey, grey, grey])
    return grey, rgb


def test_sixteen_bit_png_is_read_at_full_depth_or_scaled_to_eight_bits(tmp_path):
    grey, _ = grey_and_colour()
    wide = grey.astype(np.uint16) * 257                         # 0..255 -> 0..65535
    cv2.imwrite(str(tmp_path / "g16.png"), wide)
    np.testing.assert_array_equal(read_image(tmp_path / "g16.png"), wide)
    np.testing.assert_array_equal(read_image(tmp_path / "g16.png", eight_bit=True), grey)
    cv2.imwrite(str(tmp_path / "rgb16.png"), np.dstack([wide] * 3))
    np.testing.assert_array_equal(read_image(tmp_path / "rgb16.png", eight_bit=True), grey)


def test_palette_png_is_read_as_the_grey_of_its_colours(tmp_path):
    rng = np.random.default_rng(1)
    rgb = (rng.random((40, 60, 3)) * 255).astype(np.uint8)
    Image.fromarray(rgb).convert("P", palette=Image.Palette.ADAPTIVE, colors=64).save(tmp_path / "p.png")
    shown = np.asarray(Image.open(tmp_path / "p.png").convert("RGB"))   # the palette's colours
    expected = cv2.cvtColor(shown, cv2.COLOR_RGB2GRAY)
    got = read_image(tmp_path / "p.png")
    assert got.dtype == np.uint8 and got.shape == (40, 60)
    # OpenCV expands the palette and converts with its own fixed-point weights: rounding only
    assert np.abs(got.astype(int) - expected).max() <= 1


def test_cmyk_jpeg_is_read_as_the_grey_of_its_colours(tmp_path):
    grey, rgb = grey_and_colour(2)
    Image.fromarray(rgb).convert("CMYK").save(tmp_path / "c.jpg", quality=100)
    assert Image.open(tmp_path / "c.jpg").mode == "CMYK"
    Image.fromarray(rgb).save(tmp_path / "rgb.jpg", quality=100)
    got = read_image(tmp_path / "c.jpg")
    # not inverted, not a channel: the grey of the same picture stored as RGB, to JPEG rounding
    # (measured: 3 grey levels at most, 1 on average)
    assert np.abs(got.astype(int) - read_image(tmp_path / "rgb.jpg").astype(int)).max() <= 4
    assert np.abs(got.astype(int) - grey).mean() < 1.5


def test_headers_state_the_size_and_cut_files_are_found(tmp_path):
    grey, _ = grey_and_colour()
    for ext in (".png", ".jpg"):
        data = cv2.imencode(ext, grey)[1].tobytes()
        assert stated_size(data) == (64, 48)
        assert not is_truncated(data)
        assert is_truncated(data[:len(data) // 2]) and is_truncated(data[:-2])
        (tmp_path / f"cut{ext}").write_bytes(data[:len(data) // 2])
        with pytest.raises(ValueError, match=f"cut{ext} is truncated"):
            read_image(tmp_path / f"cut{ext}")
    assert stated_size(b"BM not an image") is None and not is_truncated(b"BM not an image")


def test_a_folder_of_mixed_sizes_names_the_first_that_differs(tmp_path):
    grey, _ = grey_and_colour()
    paths = []
    for j, im in enumerate((grey, grey, grey[:40], grey[:, :50])):
        paths.append(tmp_path / f"f{j}.png")
        cv2.imwrite(str(paths[-1]), im)
    with pytest.raises(ValueError, match=r"f2.png is 64x40 pixels, .*f0.png is 64x48"):
        read_images(paths)


def test_sixteen_bit_frames_calibrate_as_their_eight_bit_originals(tmp_path):
    """calibrate-camera reads 16-bit frames at full depth: the same grid sequence stored as 16-bit
    PNGs (x 257, the same picture) gives the same calibration as the 8-bit files."""
    sim = simulate("grid", "szeliski93-calib", frames=3, f_px=240.0, image_size=(320, 240), distance=300.0,
                   tilt_deg=135.0, step_deg=10.0, image_noise=0.5)
    results = {}
    for depth in (8, 16):
        d = tmp_path / f"in{depth}"
        d.mkdir()
        for j, im in enumerate(sim.images):
            cv2.imwrite(str(d / f"frame_{j:03d}.png"), im if depth == 8 else im.astype(np.uint16) * 257)
        out = tmp_path / f"calib{depth}.json"
        proc = subprocess.run([sys.executable, "-m", "calib.cli", str(d), "--grid", "7x7", "--pitch", "19mm",
                               "--out", str(out), "--quiet"], capture_output=True, text=True, cwd=ROOT,
                              env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
        assert proc.returncode == 0, proc.stderr
        results[depth] = json.loads(out.read_text())
    assert cv2.imread(str(tmp_path / "in16" / "frame_000.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    # the detector equalises each image to its own range: the same picture at either depth gives the
    # same centres, hence the same solution (to the solver's tolerance)
    assert results[16]["f_px"] == pytest.approx(results[8]["f_px"], rel=1e-6)
    assert results[16]["tilt_deg"] == pytest.approx(results[8]["tilt_deg"], abs=1e-5)
