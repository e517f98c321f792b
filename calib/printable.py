"""Printable calibration targets at true scale: ``calibrate-camera --make-target FILE.svg``.

Every target the calibration reads (:data:`calib.target.TARGET_KINDS`) is drawn as a list of
shapes in millimetres (:func:`target_shapes`): black dots or squares, a ChArUco board's markers cell
by cell from OpenCV's dictionary (``cv2.aruco.generateImageMarker``), a 100 mm ruler with millimetre
ticks, and the lines to check after printing (the ruler's length, the pitch, the distance between
the outer points) and the ``calibrate-camera`` options that read the target. :func:`svg_text` writes
the shapes as SVG whose user unit is the millimetre (``width="210mm"`` with ``viewBox="0 0 210
297"``), so a dot centre at ``cx="19"`` is 19 mm from the page's edge; :func:`pdf_bytes` writes the
same shapes as a PDF through reportlab where it is installed (``pip install turntable-sfm[pdf]``).

The page is A4 (portrait or landscape) when the target, its margin and the ruler fit, else A3, else
just big enough. The target is centred in the space above the ruler; its object frame is the one of
:mod:`calib.target` (``+y`` up the page).
"""

from __future__ import annotations

import io
import math
import os
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

import cv2
import numpy as np

from reconstruct.output.files import temp_beside

#: page sizes tried in order, millimetres (width, height)
PAPERS = (("A4", (210.0, 297.0)), ("A4 landscape", (297.0, 210.0)), ("A3", (297.0, 420.0)),
          ("A3 landscape", (420.0, 297.0)))
MARGIN_MM = 12.0  # white around the target and the page's printable border
FOOTER_MM = 34.0  # ruler and text under the target
RULER_MM = 100.0
TEXT_MM = 3.2  # text height (about 9 pt)


@dataclass(frozen=True)
class Shapes:
    """A page of shapes, millimetres, ``y`` down the page (SVG's and the printed sheet's).

    Attributes
    ----------
    size_mm : (width, height)
    paper : str, the paper name (``"A4"``, ...) or ``"custom"``.
    rects : (n, 4) ``x, y, w, h`` black rectangles.
    circles : (n, 3) ``cx, cy, r`` black discs.
    lines : (n, 5) ``x1, y1, x2, y2, width`` black lines.
    texts : list of ``(x, y, text)`` baseline-left, :data:`TEXT_MM` high.
    """

    size_mm: tuple
    paper: str
    rects: np.ndarray
    circles: np.ndarray
    lines: np.ndarray
    texts: list


def _points_extent_mm(target):
    """Half-width and half-height (mm) of the printed target about its object origin."""
    if target.kind == "chessboard":
        return 0.5 * (target.cols + 1) * target.pitch_mm, 0.5 * (target.rows + 1) * target.pitch_mm
    if target.kind == "charuco":
        return 0.5 * target.squares_cols * target.pitch_mm, 0.5 * target.squares_rows * target.pitch_mm
    xy = target.points_in_obj()[:, :2]
    half = np.abs(xy).max(axis=0) + target.dot_radius_mm
    return float(half[0]), float(half[1])


def _page(target):
    """``(paper name, (W, H) mm)`` of the smallest listed paper holding the target and footer."""
    hw, hh = _points_extent_mm(target)
    need_w = max(2 * hw + 2 * MARGIN_MM, RULER_MM + 2 * MARGIN_MM)
    need_h = 2 * hh + 2 * MARGIN_MM + FOOTER_MM
    for name, (w, h) in PAPERS:
        if need_w <= w and need_h <= h:
            return name, (w, h)
    return "custom", (math.ceil(need_w), math.ceil(need_h))


def _marker_rects(target):
    """``(n, 4)`` black cells of a ChArUco board's markers and its black squares, mm from the
    board's top-left corner, ``y`` down (OpenCV's board coordinates)."""
    board = target.opencv_board()
    dictionary = board.getDictionary()
    bits = dictionary.markerSize
    rects, with_marker = [], set()
    for marker_id, corners in zip(board.getIds().ravel(), board.getObjPoints()):
        corners = np.asarray(corners, float).reshape(4, 3)[:, :2]
        x0, y0 = corners.min(axis=0)
        with_marker.add((int(y0 // target.pitch_mm), int(x0 // target.pitch_mm)))
        cells = cv2.aruco.generateImageMarker(dictionary, int(marker_id), bits + 2, borderBits=1)
        cell = target.marker_mm / (bits + 2)
        for r in range(bits + 2):
            c = 0
            while c < bits + 2:  # one rectangle per run of black cells along the row
                if cells[r, c] < 128:
                    start = c
                    while c < bits + 2 and cells[r, c] < 128:
                        c += 1
                    rects.append((x0 + start * cell, y0 + r * cell, (c - start) * cell, cell))
                else:
                    c += 1
    for r in range(target.squares_rows):
        for c in range(target.squares_cols):
            if (r, c) not in with_marker:  # OpenCV puts the markers in the white squares
                rects.append((c * target.pitch_mm, r * target.pitch_mm, target.pitch_mm, target.pitch_mm))
    return np.array(rects, float)


def _check_lines(target) -> list:
    """What to measure on the print, and the options that read the target."""
    rows, cols = (target.squares_rows, target.squares_cols) if target.kind == "charuco" else (target.rows, target.cols)
    xy = target.points_in_obj()[:, :2]
    span_x, span_y = np.ptp(xy[:, 0]), np.ptp(xy[:, 1])
    what = {"dots": "dot centres", "circles": "circle centres", "asymmetric-circles": "rows of circles",
            "chessboard": "square sides", "charuco": "square sides"}[target.kind]
    options = f"--target {target.kind} --grid {rows}x{cols} --pitch {target.pitch_mm:g}mm"
    if target.dot_diameter_mm is not None:
        options += f" --dot-diameter {target.dot_diameter_mm:g}mm"
    if target.kind == "charuco":
        options += f" --dictionary {target.dictionary} --marker-size {target.marker_mm:g}mm"
    outer = "corners" if target.kind in ("chessboard", "charuco") else "centres"
    return [f"Print at 100 % (no 'fit to page'), then check: the ruler is {RULER_MM:g} mm long,",
            f"{what} {target.pitch_mm:g} mm apart, outer {outer} {span_x:g} mm x {span_y:g} mm apart.",
            f"calibrate-camera IMAGES {options}"]


def target_shapes(target) -> Shapes:
    """The page of ``target`` (see the module notes), millimetres, ``y`` down the page."""
    paper, (W, H) = _page(target)
    cx, cy = 0.5 * W, 0.5 * (H - FOOTER_MM)  # the object origin on the page
    rects, circles = np.zeros((0, 4)), np.zeros((0, 3))
    if target.kind == "chessboard":
        n_r, n_c, s = target.rows + 1, target.cols + 1, target.pitch_mm
        rects = np.array([(cx + (c - 0.5 * n_c) * s, cy + (r - 0.5 * n_r) * s, s, s)
                          for r in range(n_r) for c in range(n_c) if (r + c) % 2 == 0], float)
    elif target.kind == "charuco":
        rects = _marker_rects(target)
        rects[:, 0] += cx - 0.5 * target.squares_cols * target.pitch_mm
        rects[:, 1] += cy - 0.5 * target.squares_rows * target.pitch_mm
    else:
        xy = target.points_in_obj()[:, :2]
        circles = np.c_[cx + xy[:, 0], cy - xy[:, 1], np.full(len(xy), target.dot_radius_mm)]
    x0, y0 = 0.5 * (W - RULER_MM), H - MARGIN_MM - FOOTER_MM + 8.0  # ruler's left end, its baseline
    lines = [(x0, y0, x0 + RULER_MM, y0, 0.2)]
    for mm in range(int(RULER_MM) + 1):
        tick = 5.0 if mm % 10 == 0 else 3.0 if mm % 5 == 0 else 1.5
        lines.append((x0 + mm, y0, x0 + mm, y0 - tick, 0.15))
    texts = [(x0 + mm - 0.8, y0 - 6.0, str(mm // 10)) for mm in range(0, int(RULER_MM) + 1, 10)]
    texts.append((x0 + RULER_MM + 2.0, y0, "cm"))
    for k, line in enumerate(_check_lines(target)):
        texts.append((MARGIN_MM, y0 + 7.0 + k * 1.6 * TEXT_MM, line))
    return Shapes((W, H), paper, rects, circles, np.array(lines, float), texts)


def svg_text(shapes: Shapes) -> str:
    """SVG of a page, one user unit = 1 mm."""
    W, H = shapes.size_mm
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<svg xmlns="http://www.w3.org/2000/svg" width="{W:g}mm" height="{H:g}mm" '
           f'viewBox="0 0 {W:g} {H:g}">',
           f'<title>calibration target, {shapes.paper}, true scale: print at 100 %</title>',
           f'<rect x="0" y="0" width="{W:g}" height="{H:g}" fill="white"/>', '<g fill="black">']
    out += [f'<rect x="{x:.4f}" y="{y:.4f}" width="{w:.4f}" height="{h:.4f}"/>' for x, y, w, h in shapes.rects]
    out += [f'<circle cx="{x:.4f}" cy="{y:.4f}" r="{r:.4f}"/>' for x, y, r in shapes.circles]
    out.append('</g>')
    out += [f'<line x1="{a:.4f}" y1="{b:.4f}" x2="{c:.4f}" y2="{d:.4f}" stroke="black" '
            f'stroke-width="{w:g}"/>' for a, b, c, d, w in shapes.lines]
    out += [f'<text x="{x:.3f}" y="{y:.3f}" font-family="sans-serif" font-size="{TEXT_MM:g}">'
            f'{escape(t)}</text>' for x, y, t in shapes.texts]
    out.append('</svg>')
    return "\n".join(out) + "\n"


def pdf_bytes(shapes: Shapes) -> bytes:
    """PDF of a page through reportlab (ImportError where it is not installed)."""
    from reportlab.lib.units import mm
    from reportlab.pdfgen import canvas

    W, H = shapes.size_mm
    buf = io.BytesIO()
    pdf = canvas.Canvas(buf, pagesize=(W * mm, H * mm))
    pdf.setTitle(f"calibration target, {shapes.paper}, true scale: print at 100 %")
    flip = lambda y: (H - y) * mm  # PDF's y runs up the page
    pdf.setFillColorRGB(0, 0, 0)
    for x, y, w, h in shapes.rects:
        pdf.rect(x * mm, flip(y + h), w * mm, h * mm, stroke=0, fill=1)
    for x, y, r in shapes.circles:
        pdf.circle(x * mm, flip(y), r * mm, stroke=0, fill=1)
    for a, b, c, d, w in shapes.lines:
        pdf.setLineWidth(w * mm)
        pdf.line(a * mm, flip(b), c * mm, flip(d))
    pdf.setFont("Helvetica", TEXT_MM * mm)  # the SVG's font-size
    for x, y, t in shapes.texts:
        pdf.drawString(x * mm, flip(y), t)
    pdf.showPage()
    pdf.save()
    return buf.getvalue()


def write_target(path, target) -> str:
    """Write ``target``'s page to ``path`` (``.svg``, or ``.pdf`` through reportlab) atomically;
    returns the paper name. ValueError for another suffix or a PDF without reportlab."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".svg", ".pdf"):
        raise ValueError(f"--make-target writes .svg or .pdf, got {path.name!r}")
    if not path.parent.is_dir():
        raise ValueError(f"the folder of {path} does not exist")
    shapes = target_shapes(target)
    if suffix == ".svg":
        data = svg_text(shapes).encode()
    else:
        try:
            data = pdf_bytes(shapes)
        except ImportError:
            raise ValueError("a PDF needs reportlab (pip install turntable-sfm[pdf]); "
                             "write an .svg instead") from None
    fd, tmp = temp_beside(str(path.parent), suffix=suffix)
    try:
        with open(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return shapes.paper
