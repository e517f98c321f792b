"""Rendering of planar targets for the target tests: a flat picture of the target (``px_per_mm``
pixels per millimetre, object ``+y`` up the picture) seen through a homography, 4x supersampled."""

import cv2
import numpy as np

SUPERSAMPLE = 4


def look_at_homography(f_px, size, tilt_deg, distance_mm, turn_deg=0.0, shift_mm=(0.0, 0.0)):
    """``H_img_obj`` (object mm -> pixels) of a pinhole camera (principal point at the centre) looking
    at the object plane from ``distance_mm``, tilted by ``tilt_deg`` about the image's x axis, the
    object turned by ``turn_deg`` about its z and shifted by ``shift_mm``; object ``+x`` to the right
    and ``+y`` up in the image when ``turn_deg = 0``."""
    W, H = size
    K = np.array([[f_px, 0, (W - 1) / 2], [0, f_px, (H - 1) / 2], [0, 0, 1.0]])
    t = np.radians(tilt_deg)
    flip = np.diag([1.0, -1.0, -1.0])  # object +y up, +z towards the camera
    Rx = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    a = np.radians(turn_deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    R = Rx @ flip @ Rz
    tvec = np.array([shift_mm[0], shift_mm[1], distance_mm])
    return K @ np.column_stack([R[:, 0], R[:, 1], tvec])


def render(picture, px_per_mm, H_img_obj, size, noise=0.0, seed=0):
    """``(H, W)`` uint8 image of ``picture`` (uint8, centred on the object origin) through
    ``H_img_obj``, box-filtered from a 4x supersampled warp; Gaussian noise of ``noise`` grey
    levels (seeded). Pixel centres are integer (u, v), as in docs/conventions.md."""
    W, H = size
    rows, cols = picture.shape[:2]
    # picture pixel (col j, row i) <-> object ((j - (cols-1)/2) / k, -(i - (rows-1)/2) / k)
    A = np.array([[1 / px_per_mm, 0, -(cols - 1) / 2 / px_per_mm],
                  [0, -1 / px_per_mm, (rows - 1) / 2 / px_per_mm], [0, 0, 1.0]])
    s = SUPERSAMPLE
    S = np.array([[s, 0, (s - 1) / 2], [0, s, (s - 1) / 2], [0, 0, 1.0]])  # image px -> fine px
    fine = cv2.warpPerspective(picture, S @ H_img_obj @ A, (W * s, H * s), flags=cv2.INTER_LINEAR,
                               borderValue=128)
    image = cv2.resize(fine.astype(np.float32), (W, H), interpolation=cv2.INTER_AREA)
    if noise:
        image = image + np.random.default_rng(seed).normal(0.0, noise, image.shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def chessboard_picture(target, px_per_mm, margin_mm=20.0):
    """White sheet with ``(rows+1) x (cols+1)`` squares, black where ``row + col`` is even."""
    n_r, n_c = target.rows + 1, target.cols + 1
    side = target.pitch_mm * px_per_mm
    m = int(round(margin_mm * px_per_mm))
    pic = np.full((int(round(n_r * side)) + 2 * m, int(round(n_c * side)) + 2 * m), 255, np.uint8)
    for r in range(n_r):
        for c in range(n_c):
            if (r + c) % 2 == 0:
                y0, x0 = m + int(round(r * side)), m + int(round(c * side))
                pic[y0:m + int(round((r + 1) * side)), x0:m + int(round((c + 1) * side))] = 0
    return pic


def dots_picture(target, px_per_mm, margin_mm=20.0):
    """White sheet with the target's dots (black discs of ``dot_diameter_mm``) at its points."""
    xy = target.points_in_obj()[:, :2]
    ext = np.abs(xy).max(axis=0) + target.dot_radius_mm + margin_mm
    cols, rows = (2 * ext * px_per_mm).astype(int) | 1
    pic = np.full((rows, cols), 255, np.uint8)
    shift = 4
    for x, y in xy:
        centre = (int(round(((cols - 1) / 2 + x * px_per_mm) * 2 ** shift)),
                  int(round(((rows - 1) / 2 - y * px_per_mm) * 2 ** shift)))
        cv2.circle(pic, centre, int(round(target.dot_radius_mm * px_per_mm * 2 ** shift)), 0, -1,
                   cv2.LINE_AA, shift)
    return pic


def charuco_picture(target, px_per_mm, margin_mm=10.0):
    """OpenCV's own drawing of the board (``CharucoBoard.generateImage``) on a white margin."""
    side = int(round(target.pitch_mm * px_per_mm))
    m = int(round(margin_mm * px_per_mm))
    board = target.opencv_board().generateImage((target.squares_cols * side, target.squares_rows * side),
                                                marginSize=0)
    return cv2.copyMakeBorder(board, m, m, m, m, cv2.BORDER_CONSTANT, value=255)


def _coverage_1d(lo, hi, n):
    """Covered length of each pixel ``[j, j+1)`` (edge coordinates) by ``[lo, hi)``, ``(n,)``."""
    j = np.arange(n)
    return np.clip(np.minimum(hi, j + 1) - np.maximum(lo, j), 0.0, 1.0)


def rasterise_svg(text, px_per_mm, shift=4):
    """``(picture uint8, page (W, H) mm)`` of an SVG of :mod:`calib.printable`: its ``rect``
    elements (axis-aligned, not overlapping) by their exact pixel coverage, its ``circle`` and
    ``line`` elements by OpenCV (anti-aliased, 1/16 px positions); the white page rect skipped.
    Pixel ``j``'s centre is at ``(j + 0.5) / px_per_mm`` mm. The user unit must be the millimetre
    (``width="Wmm"`` with ``viewBox="0 0 W H"``), which this checks."""
    import re
    import xml.etree.ElementTree as ET

    root = ET.fromstring(text)
    ns = "{http://www.w3.org/2000/svg}"
    W, H = (float(root.get(k)[:-2]) for k in ("width", "height"))
    assert root.get("width").endswith("mm") and root.get("viewBox") == f"0 0 {W:g} {H:g}"
    rows, cols = int(round(H * px_per_mm)), int(round(W * px_per_mm))
    dark = np.zeros((rows, cols))
    pic = np.full((rows, cols), 255, np.uint8)
    f = px_per_mm * 2 ** shift
    for el in root.iter():
        tag = el.tag.replace(ns, "")
        g = {k: float(v) for k, v in el.attrib.items() if re.fullmatch(r"[-0-9.e]+", v)}
        if tag == "rect" and el.get("fill") != "white":
            x0, y0 = g["x"] * px_per_mm, g["y"] * px_per_mm
            x1, y1 = x0 + g["width"] * px_per_mm, y0 + g["height"] * px_per_mm
            dark += np.outer(_coverage_1d(y0, y1, rows), _coverage_1d(x0, x1, cols))
        elif tag == "circle":
            centre = tuple(int(round(v * f - 0.5 * 2 ** shift)) for v in (g["cx"], g["cy"]))
            cv2.circle(pic, centre, int(round(g["r"] * f)), 0, -1, cv2.LINE_AA, shift)
        elif tag == "line":
            a = tuple(int(round(g[k] * f - 0.5 * 2 ** shift)) for k in ("x1", "y1"))
            b = tuple(int(round(g[k] * f - 0.5 * 2 ** shift)) for k in ("x2", "y2"))
            cv2.line(pic, a, b, 0, max(1, int(round(g["stroke-width"] * px_per_mm))), cv2.LINE_AA, shift)
    pic = np.minimum(pic, np.rint(255.0 * (1.0 - np.clip(dark, 0.0, 1.0)))).astype(np.uint8)
    return pic, (W, H)
