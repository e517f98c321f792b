"""Line segments in images: detection (LSD, merged and refined on the ridge), frame-to-frame matching into
:class:`~reconstruct.features.tracks.Segments`, and labelling with the simulator's truth."""

from __future__ import annotations

import cv2
import numpy as np

from reconstruct.features.tracks import Segments


#: Image segments shorter than this (pixels) are dropped: below ~15 px the direction of a detected
#: segment is uncertain by several degrees and the turntable's curved rim breaks into such pieces.
MIN_LENGTH_PX = 15.0


def _fit_group(ends: np.ndarray) -> np.ndarray:
    """One segment ``(4,)`` through endpoint sets ``(k, 2)``: the total-least-squares line through
    them, clipped to their extreme projections."""
    m = ends.mean(0)
    _, _, Vt = np.linalg.svd(ends - m)
    d = Vt[0]
    s = (ends - m) @ d
    return np.r_[m + s.min() * d, m + s.max() * d]


def merge_collinear(segs: np.ndarray, angle_deg: float = 3.0, offset_px: float = 5.0,
                    gap_px: float = 6.0) -> np.ndarray:
    """Merge image segments ``(n, 4)`` lying on one line: the two antiparallel edges LSD finds on
    either side of a thin bright wire, and the pieces a crossing splits a line into.

    Two segments join when their directions differ by less than ``angle_deg``, both endpoints of
    each lie within ``offset_px`` of the other's line, and the gap between them along the line is
    below ``gap_px``; joined groups (transitively) are refitted by :func:`_fit_group`.
    """
    n = len(segs)
    parent = np.arange(n)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    a, b = segs[:, :2], segs[:, 2:]
    d = (b - a) / np.linalg.norm(b - a, axis=1)[:, None]
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1)
    cos_max = np.cos(np.radians(angle_deg))
    for i in range(n):
        for j in range(i + 1, n):
            if abs(d[i] @ d[j]) < cos_max:
                continue
            off = max(np.abs((np.r_[[a[j]], [b[j]]] - a[i]) @ nrm[i]).max(),
                      np.abs((np.r_[[a[i]], [b[i]]] - a[j]) @ nrm[j]).max())
            if off > offset_px:
                continue
            si = np.sort([0.0, (b[i] - a[i]) @ d[i]])
            sj = np.sort([(a[j] - a[i]) @ d[i], (b[j] - a[i]) @ d[i]])
            if max(si[0], sj[0]) - min(si[1], sj[1]) < gap_px:
                parent[root(i)] = root(j)
    roots = np.array([root(i) for i in range(n)])
    return np.array([_fit_group(np.vstack([a[roots == r], b[roots == r]])) for r in np.unique(roots)]).reshape(-1, 4)


#: sampling step (pixels) of the profiles across a segment in :func:`ridge_samples`.
RIDGE_STEP_PX = 0.25


#: a ridge sample wider (at half its height) than this times the image's median ridge width is two
#: wires blurred into one (edges that nearly coincide in the image): its peak lies between them.
#: Two 2 px wires (blur 0.7 px) offset by 0.6 px widen the peak by ~25 %; their common peak is
#: then 0.3 px off either wire.
MAX_WIDTH_RATIO = 1.25


def _ridge_peaks(prof: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ridge in each profile ``(n, k)`` sampled at ``offsets (k,)``: the local maximum nearest
    offset 0 that rises above the profile's minimum by at least half its range.

    Returns
    -------
    centre : (n,) its sub-sample offset (the parabola through it and its two neighbours), NaN
        without a ridge.
    width : (n,) its full width at half its height above the profile minimum, in the units of
        ``offsets`` (NaN without a ridge, or where the half height is not crossed on both sides).
    """
    lo = prof.min(axis=1, keepdims=True)
    tall = prof - lo >= 0.5 * (prof.max(axis=1, keepdims=True) - lo)
    inner = prof[:, 1:-1]
    peak = np.zeros(prof.shape, bool)
    peak[:, 1:-1] = (inner >= prof[:, :-2]) & (inner > prof[:, 2:]) & tall[:, 1:-1]
    dist = np.where(peak, np.abs(offsets)[None], np.inf)
    i = np.argmin(dist, axis=1)
    rows = np.arange(len(prof))
    found = np.isfinite(dist[rows, i])
    i = np.clip(i, 1, len(offsets) - 2)
    y0, y1, y2 = prof[rows, i - 1], prof[rows, i], prof[rows, i + 1]
    curv = y0 - 2 * y1 + y2
    step = offsets[1] - offsets[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        shift = np.where(curv < 0, 0.5 * (y0 - y2) / curv, 0.0)
    centre = np.where(found, offsets[i] + shift * step, np.nan)
    width = np.full(len(prof), np.nan)
    for r in np.flatnonzero(found):
        half = 0.5 * (y1[r] + lo[r, 0])
        below = np.flatnonzero(prof[r] < half)
        left, right = below[below < i[r]], below[below > i[r]]
        if left.size and right.size:
            l, h = left[-1], right[0]
            # linear crossings of the half height on either side
            x_l = offsets[l] + step * (half - prof[r, l]) / (prof[r, l + 1] - prof[r, l])
            x_h = offsets[h] - step * (half - prof[r, h]) / (prof[r, h - 1] - prof[r, h])
            width[r] = x_h - x_l
    return centre, width


def ridge_samples(image: np.ndarray, seg: np.ndarray, half_width_px: float = 4.0,
                  n_samples: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Ridge positions across a segment ``(4,)`` on a bright ridge (a thin wire).

    At ``n_samples`` places in the segment's middle 80 % (junctions at the ends bend the
    detector's lines), the intensity profile over ``±half_width_px`` gives the peak nearest the
    segment (:func:`_ridge_peaks`), so that a second wire a few pixels away neither pulls the
    estimate nor mixes into it. Sampling is bilinear in the pixel convention of
    docs/conventions.md (pixel ``(row, col)`` centred at ``(v, u) = (row, col)``).

    Returns
    -------
    points : (n_samples, 2) ridge positions in pixels (NaN where a profile has no ridge).
    width : (n_samples,) full width at half height of each ridge sample, pixels (NaN if unknown).
    """
    from scipy.ndimage import map_coordinates

    a, b = seg[:2], seg[2:]
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([-d[1], d[0]])
    t = 0.1 + 0.8 * (np.arange(n_samples) + 0.5) / n_samples
    offsets = np.arange(-half_width_px, half_width_px + RIDGE_STEP_PX / 2, RIDGE_STEP_PX)
    pts = a + t[:, None, None] * (b - a) + offsets[None, :, None] * n          # (n_samples, k, 2)
    prof = map_coordinates(image.astype(float), [pts[..., 1].ravel(), pts[..., 0].ravel()],
                           order=1, mode="nearest").reshape(pts.shape[:2])
    centre, width = _ridge_peaks(prof, offsets)
    return a + t[:, None] * (b - a) + centre[:, None] * n, width


def fit_ridge(seg: np.ndarray, points: np.ndarray, min_samples: int) -> np.ndarray | None:
    """The segment ``(4,)`` moved onto the total-least-squares line through ridge ``points (k, 2)``
    (NaN rows ignored), refitted without the points more than ``max(0.5 px, 3 robust sigma)`` off
    it (where the nearest peak jumped to another wire); the old endpoints are projected onto it.
    None with fewer than ``min_samples`` points left."""
    a, b = seg[:2], seg[2:]
    need = max(min_samples, 2)

    def tls(pts):
        m = pts.mean(0)
        return m, np.linalg.svd(pts - m)[2]

    c_pts = points[np.all(np.isfinite(points), axis=1)]
    if len(c_pts) < need:
        return None
    m, Vt = tls(c_pts)
    r = (c_pts - m) @ Vt[1]
    c_pts = c_pts[np.abs(r) <= max(0.5, 3 * 1.4826 * np.median(np.abs(r)))]
    if len(c_pts) < need:
        return None
    m, Vt = tls(c_pts)
    d2 = Vt[0] if Vt[0] @ (b - a) > 0 else -Vt[0]
    return np.r_[m + ((a - m) @ d2) * d2, m + ((b - m) @ d2) * d2]


def refine_on_ridge(image: np.ndarray, segs: np.ndarray, n_samples: int = 24,
                    max_width_ratio: float = MAX_WIDTH_RATIO) -> np.ndarray:
    """Least-squares refit of segments ``(n, 4)`` on their bright ridges (thin wires).

    Each segment's ridge samples (:func:`ridge_samples`) wider than ``max_width_ratio`` times the
    median width over all segments of the image (most wires stand alone) are dropped: there two
    wires nearly coincide and the peak lies between them. The rest give the segment's line
    (:func:`fit_ridge`); a segment left with fewer than a third of its samples is dropped.

    Returns
    -------
    (m, 4) refined segments, m <= n.
    """
    samples = [ridge_samples(image, s, n_samples=n_samples) for s in segs]
    widths = np.concatenate([w for _, w in samples]) if samples else np.zeros(0)
    if not np.any(np.isfinite(widths)):
        return np.zeros((0, 4))
    w_max = max_width_ratio * np.nanmedian(widths)
    out = []
    for s, (pts, w) in zip(segs, samples):
        with np.errstate(invalid="ignore"):
            pts = np.where((w <= w_max)[:, None], pts, np.nan)
        fit = fit_ridge(s, pts, n_samples // 3)
        if fit is not None:
            out.append(fit)
    return np.array(out).reshape(-1, 4)


def detect_segments(image: np.ndarray, min_length_px: float = MIN_LENGTH_PX,
                    ridge: bool = False) -> np.ndarray:
    """Line segments of a gray image with OpenCV's line segment detector, merged
    (:func:`merge_collinear`) so a thin wire gives one segment along its centre.

    Parameters
    ----------
    image : (H, W) uint8 gray image.
    min_length_px : float, shorter segments (after merging) are dropped.
    ridge : bool, the lines are thin bright wires (the simulator's lines scenes): refit each on its
        intensity ridge (:func:`refine_on_ridge`); segments without a ridge are dropped.

    Returns
    -------
    (n, 4) segments ``u1, v1, u2, v2`` in pixels.
    """
    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise ValueError(f"image must be a (H, W) uint8 gray image, got shape {image.shape} and dtype {image.dtype}")
    found = cv2.createLineSegmentDetector().detect(image)[0]
    if found is None:
        return np.zeros((0, 4))
    segs = merge_collinear(found.reshape(-1, 4).astype(float))
    segs = segs[np.linalg.norm(segs[:, 2:] - segs[:, :2], axis=1) >= min_length_px]
    if ridge:
        segs = refine_on_ridge(image, segs)
    return segs


#: a detected segment whose pixels differ from the sequence's per-pixel temporal median by less
#: than this many gray levels on average is part of the static scene (the turntable's rim, the
#: background); the simulator's wires are ~200 levels above the background, its noise 2.
STATIC_GRAY = 20.0


def _samples_along(segs: np.ndarray, n: int = 24) -> np.ndarray:
    """``(m, n, 2)`` points evenly along segments ``(m, 4)`` (ends excluded)."""
    s = (np.arange(n) + 0.5) / n
    return segs[:, None, :2] + s[None, :, None] * (segs[:, None, 2:] - segs[:, None, :2])


def detect_sequence(images: list, min_length_px: float = MIN_LENGTH_PX,
                    static_gray: float = STATIC_GRAY, ridge: bool = False) -> list:
    """:func:`detect_segments` in every frame, without the segments of the static scene.

    A turntable sequence has a still background: the per-pixel median over the frames is that
    background, and a segment whose pixels match it (mean absolute difference below
    ``static_gray``) does not turn with the object and is dropped.

    Parameters
    ----------
    images : list of (H, W) uint8 images, or None for a missing frame (at least 3 images).
    min_length_px, ridge : as in :func:`detect_segments`.

    Returns
    -------
    list of (n_j, 4) segment arrays (empty for missing frames), ready for :func:`match_segments`.
    """
    present = [im for im in images if im is not None]
    if len(present) < 3:
        raise ValueError(f"need at least 3 images to tell the still background, got {len(present)}")
    shapes = {np.shape(im) for im in present}
    if len(shapes) != 1:
        raise ValueError(f"all images must have one shape, got {sorted(shapes)}")
    median = np.median(np.stack(present).astype(np.float32), axis=0)
    out = []
    for im in images:
        if im is None:
            out.append(np.zeros((0, 4)))
            continue
        segs = detect_segments(im, min_length_px, ridge)
        pts = np.rint(_samples_along(segs)).astype(int)
        r = np.clip(pts[..., 1], 0, im.shape[0] - 1)
        c = np.clip(pts[..., 0], 0, im.shape[1] - 1)
        change = np.abs(im[r, c].astype(np.float32) - median[r, c]).mean(axis=1)
        out.append(segs[change >= static_gray])
    return out


def match_segments(per_frame: list, max_shift_px: float = 15.0, max_angle_deg: float = 8.0,
                   min_motion_px: float = 0.5, min_frames: int = 3) -> Segments:
    """Track image segments from frame to frame.

    Each frame's segments are matched to the previous frame's by an optimal assignment
    (``scipy.optimize.linear_sum_assignment``) on the distance between midpoints plus the
    perpendicular distance of each midpoint to the other line, gated at ``max_shift_px`` and
    ``max_angle_deg``; a matched segment is oriented like its predecessor (``uv1`` on the same
    end); an unmatched one starts a new segment id. Segments seen in fewer than ``min_frames``
    frames (two frames a few degrees apart leave a segment's depth almost free: on the rendered
    cube such a track ended 127 units off its line), and those whose midpoint never moves more than
    ``min_motion_px`` across their line (the static rim of the turntable, the background), are
    dropped.

    Parameters
    ----------
    per_frame : list of (n_j, 4) arrays, frame ``j``'s segments (an empty array for a frame
        without image).

    Returns
    -------
    Segments with frame ``j`` = list index.
    """
    from scipy.optimize import linear_sum_assignment

    rows, prev, prev_ids, next_id = [], np.zeros((0, 4)), np.zeros(0, int), 0
    for j, segs in enumerate(per_frame):
        segs = np.asarray(segs, float).reshape(-1, 4).copy()
        ids = np.full(len(segs), -1)
        if len(prev) and len(segs):
            mp, ms = (prev[:, :2] + prev[:, 2:]) / 2, (segs[:, :2] + segs[:, 2:]) / 2
            dp = prev[:, 2:] - prev[:, :2]
            dp /= np.linalg.norm(dp, axis=1)[:, None]
            ds = segs[:, 2:] - segs[:, :2]
            ds /= np.linalg.norm(ds, axis=1)[:, None]
            cos = np.abs(dp @ ds.T)
            diff = ms[None] - mp[:, None]
            perp = np.abs(diff[..., 0] * dp[:, None, 1] - diff[..., 1] * dp[:, None, 0])
            cost = np.linalg.norm(diff, axis=2) + perp
            bad = (cos < np.cos(np.radians(max_angle_deg))) | (np.linalg.norm(diff, axis=2) > max_shift_px)
            cost[bad] = 1e6
            r, c = linear_sum_assignment(cost)
            for i, k in zip(r, c):
                if cost[i, k] < 1e6:
                    ids[k] = prev_ids[i]
                    if dp[i] @ ds[k] < 0:
                        segs[k] = np.r_[segs[k, 2:], segs[k, :2]]
        for k in np.flatnonzero(ids < 0):
            ids[k], next_id = next_id, next_id + 1
        rows += [(j, int(i), *s) for i, s in zip(ids, segs)]
        if len(segs):
            prev, prev_ids = segs, ids
    if not rows:
        raise ValueError("no segments in any frame")
    arr = np.array(rows, float)
    seg_id = arr[:, 1].astype(int)
    keep = np.zeros(len(arr), bool)
    for sid in np.unique(seg_id):
        sel = np.flatnonzero(seg_id == sid)
        if sel.size < max(min_frames, 2):
            continue
        e = arr[sel, 2:]
        d0 = (e[0, 2:] - e[0, :2]) / np.linalg.norm(e[0, 2:] - e[0, :2])
        mid = (e[:, :2] + e[:, 2:]) / 2 - e[0, :2]
        # motion across the line: the extent along it varies with the detector's splits
        moved = np.max(np.abs(mid[:, 0] * d0[1] - mid[:, 1] * d0[0]))
        keep[sel] = moved > min_motion_px
    arr = arr[keep]
    return Segments(arr[:, 0].astype(int), arr[:, 1].astype(int), arr[:, 2:4], arr[:, 4:6])


def label_with_truth(segments: Segments, true_ends_px: np.ndarray, max_offset_px: float = 3.0) -> dict:
    """Which true segment each detected segment id follows, for error measures: the true segment
    whose projected lines (``true_ends_px (F, m, 2, 2)``) are nearest to the detection's endpoints
    over all the frames of its track (mean perpendicular distance, below ``max_offset_px``), among
    those whose extent holds the detection's midpoint in every frame. All frames, not the first:
    edges that coincide in one frame's image part in the next, and a track that starts on the
    common line follows one of them.

    Returns
    -------
    dict segment id -> true segment index (ids without a match are left out).
    """
    out = {}
    for sid in np.unique(segments.segment):
        rows = np.flatnonzero(segments.segment == sid)
        ends = np.stack([segments.uv1[rows], segments.uv2[rows]], axis=1)          # (k, 2, 2)
        t = true_ends_px[segments.frame[rows]]                                      # (k, m, 2, 2)
        d = t[:, :, 1] - t[:, :, 0]
        length = np.linalg.norm(d, axis=2)
        d = d / length[..., None]
        n = np.stack([-d[..., 1], d[..., 0]], axis=2)
        off = ends[:, None] - t[:, :, :1]                                           # (k, m, 2, 2)
        dist = np.abs(np.einsum("kmc,kmec->kme", n, off)).mean(axis=2)
        # the detection's midpoint must fall within the true segment's extent
        along = np.einsum("kmc,kmc->km", ends.mean(1)[:, None] - t[:, :, 0], d)
        dist[(along < 0) | (along > length)] = np.inf
        mean = dist.mean(axis=0)
        best = int(np.argmin(mean))
        if mean[best] < max_offset_px:
            out[int(sid)] = best
    return out
