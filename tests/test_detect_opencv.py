"""calib.detect against OpenCV's SimpleBlobDetector and findCirclesGrid on the same renderings.

``pytest -s tests/test_detect_opencv.py`` prints the table quoted in docs/detection.md.
"""

import cv2
import numpy as np
from scipy.spatial import cKDTree

from calib.detect import detect_dots, ellipse_centres_px, perspective_bias_px
from calib.target import DotGrid
from helpers_detect import apply_h, grid_view, render_coverage, shade

SIZE_HW = (360, 480)
TARGET = DotGrid(7, 7, 19.0, 9.5)
CONDITIONS = {  # name: (tilt_deg, blur_px, noise, gradient, f_px)
    "frontal, clean": (0.0, 0.0, 0.0, (0.0, 0.0), 800.0),
    "tilt 45, clean": (45.0, 0.0, 0.0, (0.0, 0.0), 800.0),
    "tilt 45, blur 1, noise 3": (45.0, 1.0, 3.0, (0.0, 0.0), 800.0),
    "tilt 45, blur 1, noise 3, gradient 40%": (45.0, 1.0, 3.0, (0.4, -0.3), 800.0),
    "tilt 50, wide angle (f 300 px), blur 1, noise 3": (50.0, 1.0, 3.0, (0.0, 0.0), 300.0),
}


def matched_error(found_uv, truth_uv, tol_px=2.0):
    """``(N_truth, 2)`` error of the nearest found point to each true one (NaN if none within tol;
    2 px: far above any centre error here, far below the ~20 px dot spacing)."""
    out = np.full(truth_uv.shape, np.nan)
    if len(found_uv):
        d, j = cKDTree(found_uv).query(truth_uv)
        ok = d <= tol_px
        out[ok] = found_uv[j[ok]] - truth_uv[ok]
    return out


def rms(err):
    ok = np.all(np.isfinite(err), axis=1)
    return float(np.sqrt(np.mean(np.sum(err[ok] ** 2, axis=1)))) if ok.any() else float("nan")


def compare(tilt_deg, blur_px, noise, gradient, f_px, n_views=2):
    """RMS centre errors (px) over seeded views against the projected centres H(c) and, for
    centroid methods, against the ellipse centres; plus how many dots each method found."""
    xy = TARGET.points_in_obj()[:, :2]
    r = TARGET.dot_radius_mm
    errs = {k: [] for k in ("ours", "ours corrected", "ours vs ellipse", "blob", "blob vs ellipse",
                            "circlesgrid")}
    found = {"ours": 0, "blob": 0, "circlesgrid": 0}
    for seed in range(n_views):
        H = grid_view(7, 7, 19.0, psi_deg=13.0 + 31.0 * seed, tilt_deg=tilt_deg, f_px=f_px,
                      size_hw=SIZE_HW, fill=0.8)
        img = shade(render_coverage(H, xy, r, SIZE_HW, supersample=8), blur_px=blur_px,
                    noise=noise, gradient=gradient, seed=seed)
        truth, ellipse_c = apply_h(H, xy), ellipse_centres_px(H, xy, r)
        ours = detect_dots(img, radius_range_px=(2.0, 20.0)).centres_uv
        e = matched_error(ours, truth)
        found["ours"] += np.isfinite(e[:, 0]).sum()
        errs["ours"].append(e)
        errs["ours corrected"].append(e - perspective_bias_px(H, xy, r))
        errs["ours vs ellipse"].append(matched_error(ours, ellipse_c))
        blobs = np.array([k.pt for k in cv2.SimpleBlobDetector.create().detect(img)]).reshape(-1, 2)
        e = matched_error(blobs, truth)
        found["blob"] += np.isfinite(e[:, 0]).sum()
        errs["blob"].append(e)
        errs["blob vs ellipse"].append(matched_error(blobs, ellipse_c))
        ok, grid = cv2.findCirclesGrid(img, (7, 7), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
        if ok:
            e = matched_error(grid.reshape(-1, 2), truth)
            found["circlesgrid"] += np.isfinite(e[:, 0]).sum()
            errs["circlesgrid"].append(e)
    table = {k: rms(np.concatenate(v)) if v else float("nan") for k, v in errs.items()}
    return table, {k: v / (n_views * TARGET.n_dots) for k, v in found.items()}


def test_ours_is_more_accurate_than_opencv():
    print()
    print("| condition | ours vs H(c) | ours corrected | ours vs ellipse centre | SimpleBlobDetector "
          "vs H(c) | blob vs ellipse centre | findCirclesGrid vs H(c) | found (ours/blob/grid) |")
    for name, cond in CONDITIONS.items():
        t, f = compare(*cond)
        print(f"| {name} | {t['ours']:.4f} | {t['ours corrected']:.4f} | {t['ours vs ellipse']:.4f} "
              f"| {t['blob']:.4f} | {t['blob vs ellipse']:.4f} | {t['circlesgrid']:.4f} "
              f"| {f['ours']:.2f}/{f['blob']:.2f}/{f['circlesgrid']:.2f} |")
        assert f["ours"] == 1.0
        # our centroid measures the ellipse centre: measured 0.003-0.004 px clean, 0.015 px with
        # noise 3 (2 views x 49 dots); 0.05 px would be a real loss of accuracy
        assert t["ours vs ellipse"] < 0.05
        assert t["ours corrected"] < 0.05
        assert t["ours vs ellipse"] < t["blob vs ellipse"]
