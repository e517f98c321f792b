"""calibrate-camera --make-target: the SVG parsed (true scale, the ruler), every target drawn from
its SVG and found again by its own detector, the PDF's page size."""

import re
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from calib.calibrate import observe_images
from calib.cli import main
from calib.finders import find_target
from calib.printable import FOOTER_MM, RULER_MM, target_shapes
from calib.target import make_target
from tests.helpers_targets import rasterise_svg

SVG = "{http://www.w3.org/2000/svg}"


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def test_contract_dot_centres_19mm_apart_in_the_svgs_units(tmp_path, capsys):
    out = tmp_path / "t.svg"
    code, err = _run(capsys, "--make-target", out, "--grid", "7x7", "--pitch", "19mm")
    assert code == 0, err
    root = ET.fromstring(out.read_text())
    assert root.get("width") == "210mm" and root.get("viewBox") == "0 0 210 297"  # A4, 1 unit = 1 mm
    circles = np.array([[float(c.get(k)) for k in ("cx", "cy", "r")] for c in root.iter(SVG + "circle")])
    assert len(circles) == 49
    np.testing.assert_allclose(circles[:, 2], 4.75, atol=1e-4)  # default dot diameter: half the pitch
    d = np.linalg.norm(circles[:, None, :2] - circles[None, :, :2], axis=2)
    np.fill_diagonal(d, np.inf)
    np.testing.assert_allclose(d.min(axis=1), 19.0, atol=1e-3)  # written to 1e-4 mm
    assert np.ptp(circles[:, 0]) == pytest.approx(114.0, abs=1e-3)
    # the ruler: one 100 mm line and a tick every millimetre
    lines = np.array([[float(l.get(k)) for k in ("x1", "y1", "x2", "y2")] for l in root.iter(SVG + "line")])
    lengths = np.hypot(lines[:, 2] - lines[:, 0], lines[:, 3] - lines[:, 1])
    assert np.sum(np.isclose(lengths, RULER_MM)) == 1
    ticks = np.sort(lines[lines[:, 0] == lines[:, 2], 0])
    np.testing.assert_allclose(np.diff(ticks), 1.0, atol=1e-3)
    assert len(ticks) == RULER_MM + 1
    text = " ".join(t.text for t in root.iter(SVG + "text"))
    assert "ruler is 100 mm" in text and "19 mm apart" in text and "--grid 7x7 --pitch 19mm" in text


def _expected_uv(target, page_mm, px_per_mm):
    """Pixel positions of the target's points on a page rasterised at ``px_per_mm``."""
    W, H = page_mm
    xy = target.points_in_obj()[:, :2]
    return np.c_[(0.5 * W + xy[:, 0]) * px_per_mm - 0.5, (0.5 * (H - FOOTER_MM) - xy[:, 1]) * px_per_mm - 0.5]


@pytest.mark.parametrize("kind, grid, extra", [
    ("chessboard", (4, 6), {}), ("charuco", (5, 7), dict(dictionary="5X5_100")),
    ("circles", (5, 7), {}), ("asymmetric-circles", (7, 4), {}), ("dots", (7, 7), {}),
])
def test_each_target_is_found_in_its_printed_page(tmp_path, capsys, kind, grid, extra):
    target = make_target(kind, grid, 20.0, **{("dictionary" if k == "dictionary" else k): v
                                              for k, v in extra.items()})
    out = tmp_path / "t.svg"
    options = [f"--dictionary={extra['dictionary']}"] if extra else []
    code, err = _run(capsys, "--make-target", out, "--target", kind, "--grid", f"{grid[0]}x{grid[1]}",
                     "--pitch", "20mm", *options)
    assert code == 0, err
    fine, page = rasterise_svg(out.read_text(), 8.0)
    k = 2.0  # px per mm after the 4x box filter
    image = cv2.resize(fine, None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA)
    if kind == "dots":
        uv = observe_images([image], target).uv[0]
    else:
        uv, status = find_target(image, target)
        assert status == "found", status
    assert np.isfinite(uv).all()
    err = np.linalg.norm(uv - _expected_uv(target, page, k), axis=1)
    # every point where the page puts it, labelled in the object frame (+x right, +y up the
    # page); fronto-parallel, corners on pixel edges: measured 0.029 px max (chessboard), < 0.003
    # px the others
    assert err.max() < 0.1, (kind, err.max())


def test_pdf_page_has_the_svgs_size(tmp_path, capsys):
    pytest.importorskip("reportlab", reason="reportlab (the [pdf] extra) is not installed")
    out = tmp_path / "t.pdf"
    code, err = _run(capsys, "--make-target", out, "--target", "chessboard", "--grid", "4x6", "--pitch", "30mm")
    assert code == 0, err
    data = out.read_bytes()
    assert data.startswith(b"%PDF")
    box = [float(v) for v in re.search(rb"/MediaBox \[\s*([^\]]+)\]", data).group(1).split()]
    W, H = target_shapes(make_target("chessboard", (4, 6), 30.0)).size_mm
    np.testing.assert_allclose(box[2:], [W * 72 / 25.4, H * 72 / 25.4], rtol=1e-6)  # points, 1/72 in


@pytest.mark.parametrize("argv, message", [
    (["--make-target", "{tmp}/t.png", "--grid", "7x7", "--pitch", "19mm"], ".svg or .pdf"),
    (["--make-target", "{tmp}/missing/t.svg", "--grid", "7x7", "--pitch", "19mm"], "does not exist"),
    (["{tmp}", "--make-target", "{tmp}/t.svg", "--grid", "7x7", "--pitch", "19mm"], "no IMAGES_DIR"),
    (["--make-target", "{tmp}/t.svg", "--target", "charuco", "--grid", "5x7", "--pitch", "19mm"], "--dictionary"),
])
def test_bad_make_target_input(tmp_path, capsys, argv, message):
    code, err = _run(capsys, *[a.replace("{tmp}", str(tmp_path)) for a in argv])
    assert code == 2 and len(err.strip().splitlines()) == 1 and message in err, err
    assert not list(tmp_path.glob("t.*"))
