"""Label detected dots with their ``(row, col)`` on a :class:`~calib.target.DotGrid`, and track the
labels from frame to frame.

Finding the grid in one image (:func:`label_grid`) uses no OpenCV grid finder:

1. Seeds are tried from the detection nearest the middle of all detections outwards. A seed's nearest
   neighbour gives the first lattice vector ``e1``; the nearest neighbour at 60-120 degrees to it
   gives ``e2``. Integer lattice coordinates ``(a, b)`` start at the seed.
2. The lattice grows by 4-neighbours: each free cell next to a labelled one is predicted by a
   homography fitted to the labelled cells within two steps (an affine map while only three are
   known), and takes the nearest unused detection within ``gate`` times the local spacing whose area
   agrees with its neighbours' (within a factor ``area_ratio``). Cells claimed twice take neither.
3. The labelled lattice must span the grid: the ``rows x cols`` window (either axis order)
   holding the most dots is kept, every border row and column of it must hold a dot, and at least
   ``min_fraction`` of the dots must be found. A grid partly out of the image (``image_size``
   given) is labelled from what is seen: along an axis where the lattice is shorter than the grid,
   the homography of the labelled dots must put the lattice's next row off the image (or within
   half a spacing of its border) on one side and inside it on the other; the grid's border is the
   side in view. Cut on both sides, or on neither, its offset is ambiguous and it is not labelled.
4. Orientation: of the eight ways to map ``(a, b)`` onto ``(col, row)``, only those with the object's
   ``z = x × y`` pointing towards the camera are kept. In the image (``v`` down) that means
   ``det[d uv/d col, d uv/d row] < 0``: with columns running right, rows run **up**. This leaves the
   grid's rotations (4 for a square grid, 2 otherwise). With a ``reference_uv`` (a prediction) the
   one closest to it is taken; without, the one whose ``+x`` points most to the right (``+u``).

Tracking (:class:`GridTracker`, :func:`track_grid`, :func:`track_images`) follows the paper: each dot
is searched for within a neighbourhood (``gate`` times the local spacing) of its predicted position.
The prediction extrapolates the image homography: with ``G = H_j H_{j-1}^-1``, ``H_{j+1} ~ G H_j``,
which is exact for a grid lying on a turntable turning by equal steps; the predicted displacement is
added to each dot's last measured position. When tracking fails (too few dots, inconsistent
homography) the frame is labelled afresh by :func:`label_grid` with the prediction as reference, which
keeps the labels continuous as long as the grid turned less than 45 degrees since the last good frame.
A frame where neither works is reported and skipped.

On a turntable (``GridTracker(..., turntable=True)``) a frame is also checked against the last good
one (:func:`turntable_residual_px`): the grid lies in the table plane, so mapped back through the
last good frame's homography its dots must be a rigid turn and shift of the grid. A frame that is
not (a frame of another sequence, another tilt or distance) is reported ``"rejected: ..."`` and
skipped, and the following frames are tracked from the last good frame, not from it. The first
labelled frame cannot be checked so: when more frames are rejected against it than accepted, it is
taken for the odd one and the sequence is tracked again without it
(:func:`without_a_foreign_first_frame`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.spatial import cKDTree

from calib.detect import Dots, apply_homography, detect_dots
from calib.target import DotGrid

FOUND, TRACKED, RELABELLED = "found", "tracked", "relabelled"
#: status prefix of a frame whose grid was found but does not belong to the sequence
REJECTED = "rejected"

# a residual above this fraction of the local dot spacing is not the right dot
_OUTLIER_FRACTION = 0.25
# ... nor one above this many noise standard deviations (a 2D Gaussian exceeds 5 sigma with
# probability exp(-12.5) = 4e-6, so a right dot is dropped as off its homography about never)
_OFF_HOMOGRAPHY_SIGMA = 5.0
# an unused detection this close (in pitches, per axis) to a lattice point beyond the grid is taken
# for a dot of the same lattice (see _complete)
_ON_LATTICE_PITCH = 0.1
# lattices big enough but refused (in one search frame) before the next frame is tried
_MAX_REFUSED = 3
# a frame whose dots miss the best turntable turn of the last good frame by more than this fraction
# of the dot spacing (RMS) is not of the sequence: a right one misses by its noise, distortion and
# eccentricity bias (rendered 0.5-grey-level 320x240 frames: 0.002-0.0025 of the spacing; with
# k1 = 0.2 on a 77-degree 640x480 view, 20-degree steps: 0.018-0.023), a frame of the same grid seen
# 15 degrees steeper (tests/test_reliability.py) by 1.2 spacings
_TURN_RMS_FRACTION = 0.2


@dataclass
class GridLabels:
    """The grid's dots in one image.

    Attributes
    ----------
    uv : (rows*cols, 2) float
        Pixel ``(u, v)`` of dot ``row * cols + col``; NaN where missing or when not found.
    detection_index : (rows*cols,) int
        Index into the frame's detections, -1 where missing.
    status : str
        ``"found"`` (labelled from scratch), ``"tracked"`` (from the previous frames),
        ``"relabelled"`` (tracking failed, labelled afresh against the prediction),
        ``"not found: <reason>"``, or ``"rejected: <reason>"`` (labelled, but not a turntable turn
        of the sequence's last good frame; ``uv`` keeps the labelling).
    H_img_obj : (3, 3) float or None
        Least-squares homography from object-plane millimetres ``(x, y)`` to pixels.
    rms_px : float
        RMS residual of that homography over the labelled dots (NaN if not found); it contains lens
        distortion, the eccentricity bias and noise.
    """

    uv: np.ndarray
    detection_index: np.ndarray
    status: str
    H_img_obj: np.ndarray | None = None
    rms_px: float = float("nan")

    @property
    def found(self) -> bool:
        """The grid was labelled and the frame belongs to the sequence."""
        return self.status in (FOUND, TRACKED, RELABELLED)

    @property
    def n_labelled(self) -> int:
        return int(np.sum(self.detection_index >= 0))


def _not_found(target: DotGrid, reason: str) -> GridLabels:
    return GridLabels(np.full((target.n_dots, 2), np.nan), np.full(target.n_dots, -1),
                      f"not found: {reason}")


def _check_centres(centres_uv, areas_px):
    c = np.asarray(centres_uv, float)
    if c.ndim != 2 or c.shape[1] != 2:
        raise ValueError(f"centres_uv must have shape (M, 2), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("centres_uv contains NaN or inf")
    if areas_px is None:
        return c, None
    a = np.asarray(areas_px, float)
    if a.shape != (len(c),):
        raise ValueError(f"areas_px must have shape ({len(c)},), got {a.shape}")
    return c, a


def fit_homography(src_xy, dst_uv) -> np.ndarray | None:
    """Least-squares (normalised DLT) homography mapping ``(N, 2)`` ``src_xy`` to ``dst_uv``,
    ``N >= 4``; None if degenerate."""
    src, dst = np.asarray(src_xy, np.float64), np.asarray(dst_uv, np.float64)
    if len(src) < 4:
        return None
    H, _ = cv2.findHomography(src, dst, 0)
    if H is None or not np.all(np.isfinite(H)) or abs(np.linalg.det(H)) < 1e-12 * abs(H[2, 2]) ** 3:
        return None
    return H


def _local_map(cells: np.ndarray, uv: np.ndarray):
    """Map lattice coordinates to pixels from nearby labelled cells: homography (>= 4 cells,
    both axes varying), else affine (3 non-collinear cells), else None."""
    if len(cells) >= 4 and np.ptp(cells[:, 0]) > 0 and np.ptp(cells[:, 1]) > 0:
        H = fit_homography(cells, uv)
        if H is not None:
            return lambda ab: apply_homography(H, ab)
    if len(cells) >= 3:
        A = np.c_[cells, np.ones(len(cells))]
        if np.linalg.matrix_rank(A) == 3:
            coef, *_ = np.linalg.lstsq(A, uv, rcond=None)
            return lambda ab: np.c_[ab, np.ones(len(ab))] @ coef
    return None


def _seed_basis(centres, tree, seed):
    """``(e1, e2)`` lattice vectors at a seed detection, or None."""
    k = min(9, len(centres))
    _, idx = tree.query(centres[seed], k=k)
    vecs = centres[idx[1:]] - centres[seed]
    if len(vecs) < 2:
        return None
    e1 = vecs[0]
    n1 = np.linalg.norm(e1)
    for v in vecs[1:]:
        n = np.linalg.norm(v)
        if 0.5 * n1 <= n <= 2.0 * n1 and abs(v @ e1) / (n * n1) < 0.5:  # 60..120 degrees
            return e1, v
    return None


def _grow(centres, areas, tree, seed, gate, area_ratio, max_extent):
    """Lattice ``{(a, b): detection}`` grown from ``seed``."""
    basis = _seed_basis(centres, tree, seed)
    if basis is None:
        return {}
    e1, e2 = basis
    cells = {(0, 0): seed}
    used = {seed}
    while True:
        labelled = np.array(list(cells.keys()))
        labelled_uv = centres[list(cells.values())]
        amin, amax = labelled.min(axis=0), labelled.max(axis=0)
        claims = {}
        free = {(a + da, b + db) for a, b in cells for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1))}
        for cell in free - set(cells):
            lo, hi = np.minimum(amin, cell), np.maximum(amax, cell)
            if np.any(hi - lo >= max_extent):
                continue
            near = np.max(np.abs(labelled - cell), axis=1) <= 2
            if len(cells) == 1:
                to_uv = lambda ab: centres[seed] + ab @ np.array([e1, e2])
            else:
                to_uv = _local_map(labelled[near], labelled_uv[near])
            if to_uv is None:
                continue
            p = to_uv(np.array([cell, (cell[0] + 1, cell[1]), (cell[0], cell[1] + 1)], float))
            spacing = min(np.linalg.norm(p[1] - p[0]), np.linalg.norm(p[2] - p[0]))
            d, j = tree.query(p[0])
            if d > gate * spacing or j in used:
                continue
            if areas is not None:
                ref = np.median(areas[[cells[tuple(c)] for c in labelled[near]]])
                if not (ref / area_ratio <= areas[j] <= ref * area_ratio):
                    continue
            claims.setdefault(int(j), []).append(cell)
        new = {cl[0]: j for j, cl in claims.items() if len(cl) == 1}
        if not new:
            return cells
        cells.update(new)
        used.update(new.values())


def _axis_starts(lo: int, hi: int, n: int, cut_low: bool, cut_high: bool) -> range:
    """Window starts along one lattice axis whose cells span ``lo..hi``, for a grid ``n`` long:
    every start when the cells span at least ``n`` (the window's border must then hold a cell);
    for a shorter span (a grid partly out of view) the one start that puts the grid's border on
    the side still in view, if exactly one side is cut by the image border (else none)."""
    if hi - lo + 1 >= n:
        return range(lo, hi - n + 2)
    if cut_high and not cut_low:
        return range(lo, lo + 1)
    if cut_low and not cut_high:
        return range(hi - n + 1, hi - n + 2)
    return range(0)


def _cut_sides(cells: dict, centres, image_size, a_axis: int):
    """``(low, high)``: whether the lattice's next row beyond its lowest / highest coordinate along
    ``a_axis`` falls (partly) outside the image, or within half a spacing of its border, under the
    homography of the labelled cells (False, False without ``image_size``)."""
    if image_size is None:
        return False, False
    ab = np.array(list(cells.keys()), float)
    H = fit_homography(ab, centres[list(cells.values())])
    if H is None:
        return False, False
    W, Hh = image_size
    other = np.arange(ab[:, 1 - a_axis].min(), ab[:, 1 - a_axis].max() + 1)
    out = []
    for edge, step in ((ab[:, a_axis].min(), -1.0), (ab[:, a_axis].max(), 1.0)):
        line = np.zeros((len(other), 2))
        line[:, a_axis], line[:, 1 - a_axis] = edge + step, other
        uv = apply_homography(H, line)
        inner = line.copy()
        inner[:, a_axis] = edge
        margin = 0.5 * np.linalg.norm(uv - apply_homography(H, inner), axis=1)
        inside = ((uv[:, 0] >= margin) & (uv[:, 0] <= W - 1 - margin) & (uv[:, 1] >= margin)
                  & (uv[:, 1] <= Hh - 1 - margin))
        out.append(bool(np.any(~inside)))
    return tuple(out)


def _best_window(cells: dict, rows: int, cols: int, centres=None, image_size=None):
    """The ``rows x cols`` window (lattice ``a`` along columns or along rows) with the most cells
    and every border row and column occupied, as ``({(a, b) from the window corner: detection},
    (na, nb))``, or None. With ``image_size``, a lattice shorter than the grid along an axis is
    placed by :func:`_axis_starts` (a grid partly out of view; its border rows or columns on the
    cut side stay empty)."""
    ab = np.array(list(cells.keys()))
    cut = [_cut_sides(cells, centres, image_size, axis) for axis in (0, 1)]
    best = None
    for swap in ((False, True) if rows != cols else (False,)):
        na, nb = (rows, cols) if swap else (cols, rows)
        for a0 in _axis_starts(ab[:, 0].min(), ab[:, 0].max(), na, *cut[0]):
            for b0 in _axis_starts(ab[:, 1].min(), ab[:, 1].max(), nb, *cut[1]):
                inside = ((ab[:, 0] >= a0) & (ab[:, 0] < a0 + na)
                          & (ab[:, 1] >= b0) & (ab[:, 1] < b0 + nb))
                sub = ab[inside]
                # a border row or column may be empty only on the cut side of a partial axis
                free_a = np.ptp(ab[:, 0]) + 1 < na
                free_b = np.ptp(ab[:, 1]) + 1 < nb
                if not ((np.any(sub[:, 0] == a0) or (free_a and cut[0][0]))
                        and (np.any(sub[:, 0] == a0 + na - 1) or (free_a and cut[0][1]))
                        and (np.any(sub[:, 1] == b0) or (free_b and cut[1][0]))
                        and (np.any(sub[:, 1] == b0 + nb - 1) or (free_b and cut[1][1]))):
                    continue
                if best is None or inside.sum() > best[0]:
                    best = (inside.sum(), {tuple(c - (a0, b0)): cells[tuple(c)] for c in sub}, (na, nb))
    return None if best is None else best[1:]


_D4 = [np.array(m) for m in ([[1, 0], [0, 1]], [[0, -1], [1, 0]], [[-1, 0], [0, -1]], [[0, 1], [-1, 0]],
                              [[1, 0], [0, -1]], [[-1, 0], [0, 1]], [[0, 1], [1, 0]], [[0, -1], [-1, 0]])]


def _orientations(cells: dict, extent, centres, target: DotGrid):
    """All labellings ``(det_index per dot, H_img_obj)`` of a window (its cells and its ``(na,
    nb)`` extent) with z towards the camera."""
    ab = np.array(list(cells.keys()))
    det = np.array(list(cells.values()))
    obj_xy = target.points_in_obj()[:, :2]
    na, nb = extent
    corners = np.array([[0, 0], [na - 1, 0], [0, nb - 1], [na - 1, nb - 1]])
    out = []
    for g in _D4:
        colrow = ab @ g.T
        colrow -= (corners @ g.T).min(axis=0)
        if np.ptp(corners @ g.T, axis=0).tolist() != [target.cols - 1, target.rows - 1]:
            continue
        index = target.index(colrow[:, 1], colrow[:, 0])
        H = fit_homography(obj_xy[index], centres[det])
        if H is None:
            continue
        o, x, y = apply_homography(H, np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
        ex, ey = x - o, y - o
        if ex[0] * ey[1] - ex[1] * ey[0] >= 0:  # z = x × y would point away from the camera
            continue
        labels = np.full(target.n_dots, -1)
        labels[index] = det
        out.append((labels, H, ex / np.linalg.norm(ex)))
    return out


def _finish(target, centres, detection_index, status):
    """GridLabels from a labelling, with its homography and RMS residual."""
    ok = detection_index >= 0
    uv = np.full((target.n_dots, 2), np.nan)
    uv[ok] = centres[detection_index[ok]]
    obj_xy = target.points_in_obj()[:, :2]
    H = fit_homography(obj_xy[ok], uv[ok])
    if H is None:
        return _not_found(target, "degenerate homography")
    rms = float(np.sqrt(np.mean(np.sum((apply_homography(H, obj_xy[ok]) - uv[ok]) ** 2, axis=1))))
    return GridLabels(uv, detection_index, status, H, rms)


def label_grid(centres_uv, target: DotGrid, *, areas_px=None, reference_uv=None, gate=0.3,
               area_ratio=2.5, min_fraction=0.75, max_seeds=30, image_size=None) -> GridLabels:
    """Find the grid among one image's detections and label every dot (see the module notes).

    Parameters
    ----------
    centres_uv : (M, 2) detected dot centres, pixels.
    target : DotGrid
    areas_px : (M,) optional dot areas, pixels^2; used to refuse blobs unlike their neighbours.
    reference_uv : (rows*cols, 2) optional predicted positions (NaN allowed) that choose among the
        grid's symmetric labellings; without it the first-frame rule (``+x`` most to the right) holds.
    gate : float
        Search radius as a fraction of the local dot spacing.
    area_ratio : float
        Largest factor between a dot's area and its labelled neighbours' median.
    min_fraction : float
        Fraction of the ``rows*cols`` dots that must be labelled.
    max_seeds : int
        Seeds tried before giving up.
    image_size : (W, H) pixels, optional
        With it, a grid partly out of the image is labelled from what is seen: along an axis where
        the lattice is shorter than the grid, the lattice's next row must fall off the image on
        exactly one side, and the grid's border is put on the other (module notes, step 3).

    Returns
    -------
    GridLabels with status ``"found"`` (``"relabelled"`` when ``reference_uv`` is given) or
    ``"not found: ..."``.
    """
    centres, areas = _check_centres(centres_uv, areas_px)
    if reference_uv is not None:
        reference_uv = np.asarray(reference_uv, float)
        if reference_uv.shape != (target.n_dots, 2):
            raise ValueError(f"reference_uv must have shape ({target.n_dots}, 2), "
                             f"got {reference_uv.shape}")
    need = max(4, int(np.ceil(min_fraction * target.n_dots)))
    if len(centres) < need:
        return _not_found(target, f"{len(centres)} detections, need at least {need}")
    best_count, refused = 0, 0
    for frame_uv, frame_areas in _search_frames(centres, areas):
        refused_here = 0
        tree = cKDTree(frame_uv)
        order = np.argsort(np.linalg.norm(frame_uv - np.median(frame_uv, axis=0), axis=1))
        for seed in order[:max_seeds]:
            cells = _grow(frame_uv, frame_areas, tree, int(seed), gate, area_ratio,
                          max(target.rows, target.cols) + 2)
            best_count = max(best_count, len(cells))
            if len(cells) < need:
                continue
            result = _label_lattice(cells, centres, areas, target, need, reference_uv, gate,
                                    area_ratio, image_size)
            if result is not None:
                return result
            refused += 1
            refused_here += 1
            if refused_here == _MAX_REFUSED:
                break  # the seeds keep finding the same wrong lattice: try the next search frame
    why = f", {refused} refused" if refused else ""
    return _not_found(target, f"no {target.rows}x{target.cols} lattice among {len(centres)} "
                              f"detections (largest lattice {best_count} dots{why})")


def _label_lattice(cells, centres, areas, target, need, reference_uv, gate, area_ratio, image_size=None):
    """GridLabels from a grown lattice, or None if it holds no consistent grid window (full, or
    cut by the border of an image of ``image_size``)."""
    found = _best_window(cells, target.rows, target.cols, centres, image_size)
    if found is None or len(found[0]) < need:
        return None
    window, extent = found
    options = _orientations(window, extent, centres, target)
    if not options:
        return None
    if reference_uv is None:
        labels = max(options, key=lambda o: o[2][0])[0]
        status = FOUND
    else:
        def distance(option):
            ok = (option[0] >= 0) & np.all(np.isfinite(reference_uv), axis=1)
            return np.mean(np.sum((centres[option[0][ok]] - reference_uv[ok]) ** 2, axis=1))
        labels = min(options, key=distance)[0]
        status = RELABELLED
    return _complete(_finish(target, centres, labels, status), centres, areas, target, gate,
                     area_ratio)


def _search_frames(centres, areas):
    """The detections as given, then mapped by the inverse square root of their covariance.

    The map turns the affine image of a square lattice into a square one (a rectangular grid into
    an axis-aligned rectangular one), so an oblique view whose dot spacing along one image axis is
    less than half that along the other is found too. It is symmetric positive definite: the
    orientation (z towards the camera) is unchanged, and labels always refer to the given centres.
    """
    yield centres, areas
    evals, evecs = np.linalg.eigh(np.cov((centres - centres.mean(axis=0)).T))
    if evals[0] > 1e-9 * evals[1]:
        # scale kept: the mapped cloud has the geometric-mean spread of the original
        T = evecs @ np.diag(np.sqrt(np.sqrt(evals.prod()) / evals)) @ evecs.T
        yield centres @ T.T, None if areas is None else areas * np.linalg.det(T)


def _complete(labels: GridLabels, centres, areas, target: DotGrid, gate, area_ratio):
    """Fill missing dots from unused detections at their predicted positions; then refuse the
    labelling (None) if more than a tenth of ``rows*cols`` unused dot-like detections (area within
    ``area_ratio`` of the labelled median) lie inside the grid's image, or outside it within a
    tenth of a pitch of the labelled lattice extended by a grid's size. A sheared labelling of a real lattice, or a grid
    bigger than the target, leaves exactly such dots; a correct one leaves at most some clutter."""
    if not labels.found:
        return labels
    obj_xy = target.points_in_obj()[:, :2]
    H = labels.H_img_obj
    spacing = local_spacing_px(H, target)
    index = labels.detection_index.copy()
    free = np.setdiff1d(np.arange(len(centres)), index[index >= 0])
    if len(free):
        d, j = cKDTree(centres[free]).query(apply_homography(H, obj_xy))
        fill = (index < 0) & (d <= gate * spacing)
        claimed = np.bincount(j[fill], minlength=len(free))
        fill &= claimed[j] == 1
        index[fill] = free[j[fill]]
        free = np.setdiff1d(free, free[j[fill]])
    if len(free) and areas is not None:
        ref = np.median(areas[index[index >= 0]])
        free = free[(areas[free] >= ref / area_ratio) & (areas[free] <= ref * area_ratio)]
    if len(free):
        # lattice coordinates (col, row) of the unused detections under the labelling's homography
        colrow = apply_homography(np.linalg.inv(H), centres[free]) / target.pitch_mm \
            + 0.5 * np.array([target.cols - 1, target.rows - 1])
        size = np.array([target.cols, target.rows])
        inside = np.all((colrow > -0.5) & (colrow < size - 0.5), axis=1)
        # a tenth of a pitch: the extension of a real lattice is exact under a homography (up to
        # lens distortion), while random clutter lands this close to a lattice point 4 % of the time
        on_lattice = np.all(np.abs(colrow - np.round(colrow)) <= _ON_LATTICE_PITCH, axis=1)
        near = np.all((colrow > -size - 0.5) & (colrow < 2 * size - 0.5), axis=1)
        if np.sum(inside | (on_lattice & near)) > 0.1 * target.n_dots:
            return None
    if np.array_equal(index, labels.detection_index):
        return labels
    return _finish(target, centres, index, labels.status)


def off_homography(uv, target: DotGrid) -> np.ndarray:
    """``(rows*cols,)`` bool: the labelled dots (``uv (rows*cols, 2)``, NaN where missing) off a
    homography fitted robustly (least median of squares, which holds up to half the dots wrong) to
    the labelled dots: farther than :data:`_OUTLIER_FRACTION` of the local dot spacing from it, and
    than :data:`_OFF_HOMOGRAPHY_SIGMA` times the noise the median residual implies (which keeps the
    dots of a grazing view, whose spacing along the view is a few noise levels).

    All False when fewer than 5 dots are labelled (no redundancy) or no homography is found."""
    uv = np.asarray(uv, float)
    if uv.shape != (target.n_dots, 2):
        raise ValueError(f"uv must have shape ({target.n_dots}, 2), got {uv.shape}")
    ok = np.isfinite(uv[:, 0])
    out = np.zeros(target.n_dots, bool)
    if ok.sum() < 5:
        return out
    obj_xy = target.points_in_obj()[:, :2]
    H, _ = cv2.findHomography(obj_xy[ok], uv[ok], cv2.LMEDS)
    if H is None or not np.all(np.isfinite(H)):
        return out
    residual = np.linalg.norm(apply_homography(H, obj_xy[ok]) - uv[ok], axis=1)
    # the median of a 2D Gaussian's norm is sqrt(2 ln 2) = 1.177 of its per-axis sigma
    noise_px = np.median(residual) / np.sqrt(2.0 * np.log(2.0))
    limit = np.maximum(_OUTLIER_FRACTION * local_spacing_px(H, target)[ok],
                       _OFF_HOMOGRAPHY_SIGMA * noise_px)
    out[ok] = residual > limit
    return out


def local_spacing_px(H_img_obj, target: DotGrid) -> np.ndarray:
    """``(rows*cols,)`` image distance to the nearest lattice neighbour of each dot under H."""
    xy = target.points_in_obj()[:, :2]
    p = apply_homography(H_img_obj, xy)
    px = apply_homography(H_img_obj, xy + [target.pitch_mm, 0.0])
    py = apply_homography(H_img_obj, xy + [0.0, target.pitch_mm])
    return np.minimum(np.linalg.norm(px - p, axis=1), np.linalg.norm(py - p, axis=1))


def rigid_2d(src_xy, dst_xy):
    """Least-squares rotation and shift ``dst ~ src @ R.T + t`` of ``(N, 2)`` points, ``N >= 2``
    (Kabsch, no reflection, no scale). Returns ``(R (2, 2), t (2,))``."""
    src, dst = np.asarray(src_xy, float), np.asarray(dst_xy, float)
    if src.ndim != 2 or src.shape[1] != 2 or dst.shape != src.shape or len(src) < 2:
        raise ValueError(f"src_xy and dst_xy must both have shape (N >= 2, 2), got {src.shape} "
                         f"and {dst.shape}")
    src_mean, dst_mean = src.mean(axis=0), dst.mean(axis=0)
    U, _, Vt = np.linalg.svd((src - src_mean).T @ (dst - dst_mean))
    R = (U @ np.diag([1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt).T
    return R, dst_mean - src_mean @ R.T


def turntable_residual_px(reference: GridLabels, labels: GridLabels, target: DotGrid) -> float:
    """RMS pixel distance of a frame's labelled dots from the best turntable turn of a reference
    frame's grid.

    The grid lies in the table plane, which every turn maps onto itself: the dots mapped back
    through the reference homography are a rigid motion (rotation, shift) of the grid's ``(x, y)``.
    The best one is fitted (:func:`rigid_2d`) and mapped forward again; the RMS over the labelled
    dots of its distance to them is returned. Both labellings must be found (have a homography).
    """
    if reference.H_img_obj is None or labels.H_img_obj is None:
        raise ValueError("both labellings need a homography (a found grid)")
    ok = np.isfinite(labels.uv[:, 0])
    xy = target.points_in_obj()[:, :2][ok]
    on_table = apply_homography(np.linalg.inv(reference.H_img_obj), labels.uv[ok])
    R, t = rigid_2d(xy, on_table)
    turned_uv = apply_homography(reference.H_img_obj, xy @ R.T + t)
    return float(np.sqrt(np.mean(np.sum((turned_uv - labels.uv[ok]) ** 2, axis=1))))


def associate(centres_uv, predicted_uv, gate_px, target: DotGrid, *, min_fraction=0.75):
    """Label detections by the nearest one within ``gate_px`` of each predicted dot.

    Parameters
    ----------
    centres_uv : (M, 2) detections, pixels.
    predicted_uv : (rows*cols, 2) predicted dot positions, pixels.
    gate_px : (rows*cols,) search radius of each dot, pixels.

    Returns
    -------
    GridLabels with status ``"tracked"``, or ``"not found: ..."`` if fewer than ``min_fraction`` of
    the dots were found or the homography through them is inconsistent.
    """
    centres, _ = _check_centres(centres_uv, None)
    need = max(4, int(np.ceil(min_fraction * target.n_dots)))
    if len(centres) < need:
        return _not_found(target, f"{len(centres)} detections near the prediction, need {need}")
    d, j = cKDTree(centres).query(predicted_uv)
    index = np.where(d <= gate_px, j, -1)
    taken = np.bincount(index[index >= 0], minlength=len(centres))
    index[(index >= 0) & (taken[np.maximum(index, 0)] > 1)] = -1  # claimed twice: neither
    if np.sum(index >= 0) < need:
        return _not_found(target, f"{np.sum(index >= 0)} dots near the prediction, need {need}")
    uv = np.where((index >= 0)[:, None], centres[np.maximum(index, 0)], np.nan)
    bad = off_homography(uv, target)
    if np.any(bad):
        index[bad] = -1
        if np.sum(index >= 0) < need:
            return _not_found(target, "tracked dots do not fit one homography")
    return _finish(target, centres, index, TRACKED)


class GridTracker:
    """Frame-to-frame labelling of one grid (see the module notes).

    Use :meth:`predict` for the expected positions of the next frame, :meth:`label` to label a
    frame's detections, then :meth:`accept` the result (which, with ``turntable=True``, first
    rejects a frame that is no turntable turn of the last good one and returns what it recorded);
    :func:`track_grid` does all three.
    """

    def __init__(self, target: DotGrid, *, gate=0.35, min_fraction=0.75, turntable=False,
                 **label_kwargs):
        self.target = target
        self.gate = gate
        self.min_fraction = min_fraction
        self.turntable = turntable
        self.label_kwargs = label_kwargs
        self._good = []  # [(frame_number, GridLabels)] of the last two good frames

    def predict(self, frame_number: int):
        """``(uv (rows*cols, 2), gate_px (rows*cols,))`` expected in ``frame_number``, or None before
        the first good frame."""
        if not self._good:
            return None
        j2, last = self._good[-1]
        H_pred = last.H_img_obj
        if len(self._good) == 2 and self._good[0][0] == j2 - 1 and frame_number > j2:
            G = last.H_img_obj @ np.linalg.inv(self._good[0][1].H_img_obj)
            H_pred = np.linalg.matrix_power(G, frame_number - j2) @ last.H_img_obj
        xy = self.target.points_in_obj()[:, :2]
        moved = apply_homography(H_pred, xy)
        shift = moved - apply_homography(last.H_img_obj, xy)
        uv = np.where(np.isfinite(last.uv), last.uv + shift, moved)
        return uv, self.gate * local_spacing_px(H_pred, self.target)

    def label(self, frame_number: int, centres_uv, areas_px=None, *, track=True,
              image_size=None) -> GridLabels:
        """Label one frame's detections: tracked if possible (``track=True``), else labelled afresh
        (with the prediction as reference; ``image_size`` lets a grid partly out of view be
        labelled, :func:`label_grid`)."""
        prediction = self.predict(frame_number)
        if track and prediction is not None:
            tracked = associate(centres_uv, *prediction, self.target,
                                min_fraction=self.min_fraction)
            if tracked.found:
                return tracked
        return label_grid(centres_uv, self.target, areas_px=areas_px,
                          reference_uv=None if prediction is None else prediction[0],
                          min_fraction=self.min_fraction, image_size=image_size, **self.label_kwargs)

    def accept(self, frame_number: int, labels: GridLabels) -> GridLabels:
        """Record a frame's result and return it; frames not found (or, on a turntable, rejected
        by :meth:`vet`) do not change the prediction."""
        labels = self.vet(labels)
        if labels.found:
            self._good = (self._good + [(frame_number, labels)])[-2:]
        return labels

    def vet(self, labels: GridLabels) -> GridLabels:
        """On a turntable, ``labels`` as ``"rejected: ..."`` if they are no turntable turn of the
        last good frame (:func:`turntable_residual_px` above :data:`_TURN_RMS_FRACTION` of the dot
        spacing); else ``labels`` unchanged."""
        if not (self.turntable and labels.found and self._good):
            return labels
        j_ref, reference = self._good[-1]
        residual = turntable_residual_px(reference, labels, self.target)
        limit = _TURN_RMS_FRACTION * float(np.min(local_spacing_px(labels.H_img_obj, self.target)))
        if residual <= limit:
            return labels
        return replace(labels, status=f"{REJECTED}: no turntable turn of frame {j_ref} ({residual:.2g} px "
                                      f"RMS from the best turn, limit {limit:.2g} px): another tilt, "
                                      "distance or sequence")


def track_grid(centres_per_frame, target: DotGrid, *, areas_per_frame=None, **tracker_kwargs):
    """Label a sequence of frames' detections continuously.

    Parameters
    ----------
    centres_per_frame : sequence of (M_j, 2) arrays, pixels.
    areas_per_frame : optional sequence of (M_j,) arrays, pixels^2.

    Returns
    -------
    list of GridLabels, one per frame (``status`` says which were not found).
    """
    def track(skip):
        tracker = GridTracker(target, **tracker_kwargs)
        out = []
        for j, centres in enumerate(centres_per_frame):
            if j in skip:
                out.append(_not_found(target, "skipped"))
                continue
            labels = tracker.label(j, centres, None if areas_per_frame is None else areas_per_frame[j])
            out.append(tracker.accept(j, labels))
        return out, None

    return without_a_foreign_first_frame(track, tracker_kwargs.get("turntable", False))[0]


def without_a_foreign_first_frame(track, turntable: bool):
    """Track a sequence; on a turntable again without its first labelled frame if that is the odd one.

    The turntable check (:meth:`GridTracker.vet`) trusts the first labelled frame. When more frames
    are rejected against it than accepted after it, the sequence is tracked again without it, and
    the run labelling more frames is kept, with that frame ``"rejected: ..."``.

    Parameters
    ----------
    track : callable(skip: frozenset of frame numbers) -> (list of GridLabels, payload)
        Labels the sequence (a ``"not found"`` placeholder for every skipped frame).
    turntable : bool
        False: ``track`` once, nothing skipped.

    Returns
    -------
    (list of GridLabels, payload) of the run kept.
    """
    labels, payload = track(frozenset())
    if not turntable:
        return labels, payload
    found = [j for j, lab in enumerate(labels) if lab.found]
    n_rejected = sum(lab.status.startswith(REJECTED) for lab in labels)
    if not found or n_rejected <= len(found) - 1:
        return labels, payload
    first = found[0]
    again, payload_again = track(frozenset({first}))
    n_again = sum(lab.found for lab in again)
    if n_again <= len(found):
        return labels, payload
    again[first] = replace(labels[first], status=f"{REJECTED}: the {n_again} frames found without it are "
                                                 "turntable turns of each other, not of it: another "
                                                 "tilt, distance or sequence")
    return again, payload_again


def track_images(images, target: DotGrid, *, radius_range_px=(3.0, 40.0), detect_kwargs=None,
                 plausible=None, progress=None, **tracker_kwargs):
    """Detect and label the grid in a sequence of images.

    The first image (and any image after a failure to track) is searched whole; later images only
    within the tracking neighbourhood of the predicted dots, and searched whole if that fails
    (:func:`label_image`). A ``None`` image (a missing frame, as the simulator writes them) is
    reported as ``"not found: no image"`` and skipped. With ``turntable=True`` a sequence whose
    first labelled frame is the odd one is tracked again without it
    (:func:`without_a_foreign_first_frame`).

    Parameters
    ----------
    plausible : optional callable(GridLabels) -> bool
        A check of a found labelling (see :func:`label_image`).
    progress : optional wrapper of each pass's ``[(frame number, image)]`` list (e.g. tqdm).
    tracker_kwargs : :class:`GridTracker`'s options.

    Returns
    -------
    (list of GridLabels, list of Dots or None), one each per image; labels index into those
    detections.
    """
    def track(skip):
        tracker = GridTracker(target, **tracker_kwargs)
        labels_out, dots_out = [], []
        for j, image in (enumerate(images) if progress is None else progress(list(enumerate(images)))):
            if image is None or j in skip:
                labels_out.append(_not_found(target, "no image" if image is None else "skipped"))
                dots_out.append(None)
                continue
            labels, dots = label_image(image, j, tracker, radius_range_px, detect_kwargs=detect_kwargs,
                                       plausible=plausible)
            labels_out.append(tracker.accept(j, labels))
            dots_out.append(dots)
        return labels_out, dots_out

    return without_a_foreign_first_frame(track, tracker_kwargs.get("turntable", False))


def label_image(image, frame_number: int, tracker: GridTracker, radius_range_px, *,
                detect_kwargs=None, plausible=None):
    """``(GridLabels, Dots)`` of one image, not yet :meth:`~GridTracker.accept`-ed: its dots near
    the tracker's prediction tracked (:func:`associate`), else the whole image searched and
    labelled (:meth:`GridTracker.label`).

    Parameters
    ----------
    radius_range_px : (lo, hi) dot radii to look for, pixels.
    detect_kwargs : optional dict of further :func:`calib.detect.detect_dots` options.
    plausible : optional callable(GridLabels) -> bool
        A check of a found labelling (e.g. :func:`calib.calibrate.plausible`: its homography fits
        its dots). With it, the tracked labelling must also pass it, the whole image is labelled
        afresh (not tracked first), and a found labelling that fails it is refused as ``"not found:
        labelling fits no homography (<rms> px)"``.
    """
    detect_kwargs = dict(detect_kwargs or {})
    keep = (lambda labels: labels.found) if plausible is None else plausible
    prediction = tracker.predict(frame_number)
    if prediction is not None:
        dots = detect_dots(image, radius_range_px, near_uv=prediction[0],
                           near_radius_px=float(np.max(prediction[1])), **detect_kwargs)
        labels = associate(dots.centres_uv, *prediction, tracker.target,
                           min_fraction=tracker.min_fraction)
        if keep(labels):
            return labels, dots
    dots = detect_dots(image, radius_range_px, **detect_kwargs)
    labels = tracker.label(frame_number, dots.centres_uv, dots.areas_px, track=plausible is None,
                           image_size=(image.shape[1], image.shape[0]))
    if plausible is not None and labels.found and not plausible(labels):
        labels = _not_found(tracker.target, f"labelling fits no homography ({labels.rms_px:.2g} px)")
    return labels, dots


def draw_labels(image, labels: GridLabels, target: DotGrid, dots: Dots | None = None) -> np.ndarray:
    """A BGR uint8 picture of the labelling: detections (grey ellipses), labelled dots with their
    ``row,col``, and the object ``x`` (red) and ``y`` (green) axes from the fitted homography."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = cv2.normalize(img.astype(np.float64), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    vis = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img[:, :, :3].copy()
    if dots is not None:
        for e in dots.ellipses:
            cv2.ellipse(vis, ((e[0], e[1]), (2 * e[2], 2 * e[3]), e[4]), (160, 160, 160), 1,
                        cv2.LINE_AA)
    for i, (u, v) in enumerate(labels.uv):
        if not np.isfinite(u):
            continue
        row, col = divmod(i, target.cols)
        cv2.circle(vis, (int(round(u)), int(round(v))), 3, (0, 200, 255), -1, cv2.LINE_AA)
        for colour, thickness in (((255, 255, 255), 3), ((160, 40, 0), 1)):  # outlined text
            cv2.putText(vis, f"{row},{col}", (int(u) + 4, int(v) - 4), cv2.FONT_HERSHEY_SIMPLEX,
                        0.35, colour, thickness, cv2.LINE_AA)
    if labels.H_img_obj is not None:
        o, x, y = apply_homography(labels.H_img_obj, np.array(
            [[0.0, 0.0], [2 * target.pitch_mm, 0.0], [0.0, 2 * target.pitch_mm]]))
        for end, colour in ((x, (0, 0, 255)), (y, (0, 180, 0))):
            cv2.arrowedLine(vis, tuple(int(round(c)) for c in o), tuple(int(round(c)) for c in end),
                            colour, 2, cv2.LINE_AA, tipLength=0.15)
    text = f"{labels.status}: {labels.n_labelled}/{target.n_dots} dots"
    for colour, thickness in (((255, 255, 255), 4), ((0, 0, 200), 1)):
        cv2.putText(vis, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, colour, thickness,
                    cv2.LINE_AA)
    return vis
