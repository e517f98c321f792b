"""Dark-dot detection with sub-pixel centres, and the perspective (eccentricity) bias of dot centres.

Pipeline (Szeliski & Kang 1993, section 7, plus a sub-pixel stage):

1. Histogram equalisation of the grey image (``cv2.equalizeHist``), for the detection stage only.
2. Correlation with the paper's conical template: weight -8 at the centre rising linearly to 1 at the
   template radius ``R``. We subtract the template's mean (so flat regions and linear illumination
   gradients give zero response; the paper does not say how it handled that) and normalise it so an
   ideal black dot on white scores 1. A dark disc of radius ``a`` responds most at ``R = 1.5 a``, so
   the template is run at dot radii spaced by sqrt(2) over ``radius_range_px``; local maxima above
   ``min_score`` are candidates, strongest first.
3. Each candidate is segmented on a local window of the *original* image: threshold half-way between
   its dark centre and the window's bright level, keep the connected blob under the peak, reject blobs
   touching the image border or too small / too large (the paper's size gating).
4. Local background: a plane fitted (with one robust re-fit) to the window pixels away from any dark
   blob, plus a normalised convolution (Gaussian of the margin's width) of the residual background
   pixels, so that both gradients and the soft shadow edges of real photos are followed up to the
   dot's rim (on the BoofCV photo with a shadow this took the homography RMS from 0.71 to 0.52 px,
   level with OpenCV's centres). Coverage of each pixel is
   ``clip((b - I) / (kappa b), 0, 1)`` with ``b`` the background plane and ``kappa`` the blob's
   contrast; a multiplicative illumination change cancels in this ratio. The centre is the
   coverage-weighted centroid over the blob dilated by a blur margin, with the blur tails of other
   dark regions (neighbours, the sheet's edge) within reach measured beside the dot and subtracted
   (the sheet's edge as a fitted blurred straight edge or corner);
   the area is the summed coverage and the ellipse comes from the coverage's second moments, both
   over that support split Voronoi-wise from the other dark regions.

Pixel convention: ``(u, v)`` = (column, row), origin at the centre of the top-left pixel.

The image of a circle's centre is not the centre of its image ellipse (the eccentricity bias, up to a
few tenths of a pixel for big tilted dots). :func:`ellipse_centres_px` predicts the ellipse centre
from a homography analytically; a calibration corrects its detections with
``corrected = measured - perspective_bias_px(H, ...)`` and iterates with the refined ``H``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree
from scipy.optimize import least_squares
from scipy.special import ndtr, ndtri

_DTYPES = (np.uint8, np.uint16, np.float32, np.float64)
# summed coverage / area of the moments ellipse: 1 for a filled ellipse (0.95 for a square); blur
# inflates the moments (a 3 px semi-axis under 0.7 px blur gives 0.8, a 2 px one under 1.5 px
# blur 0.55), a ring or crescent of width w and radius R gives about w / R
_ELLIPSE_FILL_RANGE = (0.5, 1.3)
_TAIL_REACH_PX = 2.5  # another dark region's blur tail is subtracted this far from it (pixels)
_FAR_PX = _TAIL_REACH_PX + 2.5  # a region this far (Euclidean) from a dot's support: no tail on it
_T_CLIP_FAR, _T_CLIP_IN = -ndtri(1e-9), -ndtri(1.0 - 1e-9)  # the smooth distance's clip (px)
_TAIL_ZERO_PX = 1.0  # nearer than this to another dark region, a pixel is counted as not this dot's
# largest RMS coverage residual of an accepted edge fit: on the paper rig straight edges and corners
# fit to 0.003-0.011 (noise 0.003), a corner fitted as one edge leaves 0.027-0.17
_EDGE_FIT_MAX_RMS = 0.02
_MIN_BACKGROUND_PX = 10  # bright pixels needed around a blob for its background plane (3 unknowns)


@dataclass
class Dots:
    """Dots found in one image, strongest first. ``M`` dots.

    Attributes
    ----------
    centres_uv : (M, 2) float
        Sub-pixel centres ``(u, v)`` in pixels.
    areas_px : (M,) float
        Summed coverage, pixels^2 (the dot's image area).
    ellipses : (M, 5) float
        ``(u, v, semi_major_px, semi_minor_px, angle_deg)`` from the coverage's second moments (the
        equivalent uniform ellipse; ``angle_deg`` from +u towards +v, in [0, 180)). Blur enlarges the
        axes by about the blur variance; the centre is unaffected.
    contrast : (M,) float
        ``kappa = (background - dot) / background`` in (0, 1].
    quality : (M,) float
        Peak normalised template response on the equalised image (about 1 for an ideal dot).
    status : str
        ``"ok"`` or why nothing was found.
    rejected : dict
        Number of candidates refused, by reason (``"too large"``, ``"low contrast"``, ...).
    """

    centres_uv: np.ndarray
    areas_px: np.ndarray
    ellipses: np.ndarray
    contrast: np.ndarray
    quality: np.ndarray
    status: str = "ok"
    rejected: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.centres_uv)


def as_gray(image) -> np.ndarray:
    """Validate an image and return it as a float64 grey ``(H, W)`` array.

    Accepts ``(H, W)``, ``(H, W, 1)``, ``(H, W, 3)`` BGR or ``(H, W, 4)`` BGRA arrays of dtype
    uint8, uint16, float32 or float64 (OpenCV's channel order), at least 8 x 8 pixels, finite.
    """
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype not in _DTYPES:
        raise ValueError(f"image dtype must be uint8, uint16, float32 or float64, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] in (1, 3, 4):
        if image.shape[2] == 1:
            image = image[:, :, 0]
        else:
            code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
            image = cv2.cvtColor(np.ascontiguousarray(image.astype(np.float32)), code)
    elif image.ndim != 2:
        raise ValueError(f"image must have shape (H, W) or (H, W, 1|3|4), got {image.shape}")
    if image.shape[0] < 8 or image.shape[1] < 8:
        raise ValueError(f"image must be at least 8 x 8 pixels, got {image.shape[:2]}")
    gray = image.astype(np.float64)
    if not np.all(np.isfinite(gray)):
        raise ValueError("image contains NaN or inf")
    return gray


def equalised_u8(gray: np.ndarray) -> np.ndarray:
    """Histogram-equalised uint8 copy of a float grey image (its range stretched to 0..255 first)."""
    lo, hi = float(gray.min()), float(gray.max())
    scaled = np.zeros(gray.shape, np.uint8) if hi <= lo else \
        np.clip(np.rint((gray - lo) * (255.0 / (hi - lo))), 0, 255).astype(np.uint8)
    return cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(scaled)


def conical_template(dot_radius_px: float) -> np.ndarray:
    """The paper's conical template for dots of radius ``dot_radius_px``, zero-mean, normalised.

    Radius ``R = 1.5 * dot_radius_px``; weight ``-8 + 9 r / R`` inside ``R``, 0 outside, minus its
    mean inside ``R``, scaled so that a black (0) dot of radius ``2R/3`` on white (1) responds 1.

    Returns
    -------
    (2k+1, 2k+1) float64 kernel, ``k = ceil(R)``.
    """
    R = 1.5 * float(dot_radius_px)
    k = int(np.ceil(R))
    y, x = np.mgrid[-k:k + 1, -k:k + 1]
    r = np.hypot(x, y)
    inside = r <= R
    t = np.where(inside, -8.0 + 9.0 * r / R, 0.0)
    t[inside] -= t[inside].mean()
    ideal = -(t * (r <= 2.0 * R / 3.0)).sum()  # response to a unit-contrast dark disc of radius 2R/3
    return t / ideal


def _radii(radius_range_px) -> np.ndarray:
    lo, hi = radius_range_px
    n = int(np.floor(np.log(hi / lo) / np.log(np.sqrt(2.0)))) + 1
    return lo * np.sqrt(2.0) ** np.arange(n)


def _candidates(gray: np.ndarray, radii: np.ndarray, min_score: float,
                min_contrast: float) -> np.ndarray:
    """``(K, 4)`` rows ``(u, v, dot_radius_px, score)`` of template peaks, strongest first.

    ``score`` is the response on the equalised image. Peaks whose response on the original image
    (which, normalised, estimates the dot's contrast in grey levels) is below half of
    ``min_contrast`` times the local bright level are dropped before any refinement: on a mostly
    white target, equalisation turns background noise into peaks of a similar score.
    """
    eq = equalised_u8(gray).astype(np.float32) / 255.0
    raw = gray.astype(np.float32)
    found = []
    for a in radii:
        t = conical_template(a)
        resp = cv2.filter2D(eq, cv2.CV_32F, t.astype(np.float32), borderType=cv2.BORDER_REPLICATE)
        size = 2 * int(np.ceil(a)) + 1
        local_max = cv2.dilate(resp, np.ones((size, size), np.uint8))
        v, u = np.nonzero((resp >= local_max) & (resp > min_score))
        contrast = _correlate_at(gray, t, u, v)  # at the peaks only: there are tens to hundreds
        bright = cv2.dilate(raw, np.ones((2 * size + 1, 2 * size + 1), np.uint8))[v, u]
        keep = contrast >= 0.5 * min_contrast * bright
        found.append(np.c_[u[keep], v[keep], np.full(keep.sum(), a), resp[v[keep], u[keep]]])
    cand = np.concatenate(found) if found else np.zeros((0, 4))
    return cand[np.argsort(-cand[:, 3], kind="stable")]


def _correlate_at(image: np.ndarray, kernel: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``(K,)`` correlation of ``image`` with an odd square ``kernel`` (centred) at pixels ``(u, v)``,
    the image continued by replication: ``cv2.filter2D`` at those pixels only."""
    k = kernel.shape[0] // 2
    padded = cv2.copyMakeBorder(image, k, k, k, k, cv2.BORDER_REPLICATE)
    windows = np.lib.stride_tricks.sliding_window_view(padded, kernel.shape)
    return np.einsum("kij,ij->k", windows[v, u], kernel)


def _fit_background_plane(x, y, values):
    """Least-squares plane ``c0 + c1 x + c2 y`` with one re-fit without 3-sigma (MAD) outliers."""
    A = np.c_[np.ones_like(x), x, y]
    keep = np.ones(len(values), bool)
    for _ in range(2):
        # normal equations: 3 unknowns, coordinates about the peak (well conditioned), and 20x
        # cheaper than lstsq's SVD of the (n, 3) matrix
        Ak = A[keep]
        coef = np.linalg.solve(Ak.T @ Ak, Ak.T @ values[keep])
        res = values - A @ coef
        mad = 1.4826 * np.median(np.abs(res[keep])) + 1e-9
        keep = np.abs(res) <= 3.0 * mad
    return coef


def _smooth_fill(values, known, sigma_px):
    """Normalised convolution: a Gaussian (sigma ``sigma_px``) average of ``values`` over the
    ``known`` pixels, defined everywhere (0 where no known pixel is near)."""
    ks = (0, 0)
    num = cv2.GaussianBlur(np.where(known, values, 0.0), ks, sigma_px, borderType=cv2.BORDER_CONSTANT)
    den = cv2.GaussianBlur(known.astype(np.float64), ks, sigma_px, borderType=cv2.BORDER_CONSTANT)
    return np.where(den > 1e-6, num / np.maximum(den, 1e-6), 0.0)


def _moments_ellipse(cov_w, uu, vv):
    """Centre, area and ellipse ``(u, v, A, B, angle_deg)`` of a coverage patch."""
    m = cov_w.sum()
    cu, cv = (cov_w * uu).sum() / m, (cov_w * vv).sum() / m
    du, dv = uu - cu, vv - cv
    # moments about the pixel centres: for a pixelated disc of radius >= 3 px the axes come out
    # < 0.06 px too long (partly covered edge pixels put their mass at the pixel centre)
    s = np.array([[(cov_w * du * du).sum(), (cov_w * du * dv).sum()],
                  [(cov_w * du * dv).sum(), (cov_w * dv * dv).sum()]]) / m
    evals, evecs = np.linalg.eigh(s)
    semi_minor, semi_major = 2.0 * np.sqrt(np.maximum(evals, 0.0))  # uniform ellipse: var = a^2/4
    angle = np.degrees(np.arctan2(evecs[1, 1], evecs[0, 1])) % 180.0
    return cu, cv, m, (cu, cv, semi_major, semi_minor, angle)


def _smooth_distance_px(region: np.ndarray, scale_px: float = 1.0) -> np.ndarray:
    """Smooth signed distance (pixels, negative inside) to a pixel ``region``:
    ``-scale Phi^-1(G * region)`` with ``G`` a Gaussian of std ``scale`` (the exact distance for a
    straight edge through pixel-sized steps; corners count as nearer, as their blur tails are
    darker). The region is continued beyond the array by replication."""
    blurred = cv2.GaussianBlur(region.astype(np.float64), (0, 0), scale_px, borderType=cv2.BORDER_REPLICATE)
    # -Phi^-1 of the blur clipped to [1e-9, 1 - 1e-9], evaluated only where it is not clipped
    # (within a few pixels of the region's rim): half the cost, the same values
    t = np.where(blurred <= 0.5, _T_CLIP_FAR, _T_CLIP_IN)
    mid = (blurred > 1e-9) & (blurred < 1.0 - 1e-9)
    t[mid] = -ndtri(blurred[mid])
    return scale_px * t


def _edge_coverage(edge, u, v):
    """Coverage of a blurred dark region bounded by one straight edge, or by two (a corner of the
    sheet; the dark region is the union of the half-planes).

    ``edge = (sigma_px, amplitude, theta_1, d_1[, theta_2, d_2])``: coverage
    ``amplitude * (1 - prod_i Phi(-s_i))`` with ``s_i = (u cos theta_i + v sin theta_i - d_i) / sigma``
    (positive on the dark side); for one edge ``amplitude * Phi(s_1)``. The product is exact for a
    Gaussian blur of perpendicular edges and is taken as the model for any corner angle.
    """
    sigma, amplitude = edge[0], edge[1]
    bright = 1.0
    for theta, d in zip(edge[2::2], edge[3::2]):
        bright = bright * ndtr((d - u * np.cos(theta) - v * np.sin(theta)) / sigma)
    return amplitude * (1.0 - bright)


def _edge_distance_px(edge, u, v):
    """Signed distance (pixels) to the fitted dark region of :func:`_edge_coverage`, positive on
    the bright side (the distance to a union of half-planes is the least of the distances)."""
    return np.min([d - u * np.cos(theta) - v * np.sin(theta)
                   for theta, d in zip(edge[2::2], edge[3::2])], axis=0)


def _edge_start(u, v, t_px, gu, gv, n_edges):
    """Starting lines ``[theta_1, d_1, ...]`` from the smooth distance ``t_px`` and its gradient
    ``(gu, gv)`` at pixels near the region's rim: one direction, or two (2-means on the normals)."""
    normal = -np.c_[gu, gv] / np.maximum(np.hypot(gu, gv), 1e-9)[:, None]
    centres = [normal.mean(axis=0)]
    if n_edges == 2:
        first = normal[np.argmin(normal @ centres[0])]
        centres = [first, normal[np.argmin(normal @ first)]]
        for _ in range(5):
            near = np.argmax(normal @ np.array(centres).T, axis=1)
            centres = [normal[near == i].mean(axis=0) if np.any(near == i) else centres[i]
                       for i in range(2)]
    lines = []
    for c in centres:
        theta = np.arctan2(c[1], c[0])
        aligned = normal @ (np.cos(theta), np.sin(theta)) > np.cos(np.radians(10.0))
        if aligned.sum() < 3:
            return None
        lines += [theta, np.median((u * np.cos(theta) + v * np.sin(theta) + t_px)[aligned])]
    return lines


def _fit_blurred_edge(coverage, u, v, t_px, gu, gv, max_rms=_EDGE_FIT_MAX_RMS):
    """Fit a blurred straight edge, or failing that a blurred corner of two edges, to the pixels
    that show one dark region alone.

    Parameters
    ----------
    coverage : (n,) float, coverage of the pixels (the region's darkness, in this dot's contrast).
    u, v : (n,) pixel coordinates.
    t_px : (n,) smooth signed distance of the pixels to the region; ``gu, gv`` its gradient.
    max_rms : float, largest RMS residual (coverage) accepted.

    Returns
    -------
    ``edge`` of :func:`_edge_coverage`, or None when the pixels are too few or neither model fits
    (the region is a neighbouring dot, or bent otherwise).
    """
    rim = np.abs(t_px) < 1.0
    if len(coverage) < 12 or rim.sum() < 6:
        return None
    u_c, v_c = u.mean(), v.mean()  # fit about the pixels' mean, for conditioning
    inside = coverage[t_px < -1.5]
    amplitude = float(np.median(inside)) if inside.size else 1.0
    for n_edges in (1, 2):
        lines = _edge_start(u[rim] - u_c, v[rim] - v_c, t_px[rim], gu[rim], gv[rim], n_edges)
        if lines is None:
            continue
        fit = least_squares(lambda p: _edge_coverage(p, u - u_c, v - v_c) - coverage,
                            [0.8, amplitude] + lines, x_scale=[0.1, 0.05] + [0.05, 0.1] * n_edges,
                            bounds=([0.2, 0.1] + [-np.inf] * 2 * n_edges,
                                    [3.0, 3.0] + [np.inf] * 2 * n_edges))
        if np.sqrt(np.mean(fit.fun ** 2)) <= max_rms:
            edge = list(fit.x)
            for i in range(2, len(edge), 2):  # back to patch coordinates
                edge[i + 1] += u_c * np.cos(edge[i]) + v_c * np.sin(edge[i])
            return edge
    return None


def _reaches_border(mask: np.ndarray) -> bool:
    """Whether a patch's pixel mask touches the patch's border."""
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def _tail_subtracted_centre(coverage, uu, vv, labels, own_label, support, reach_px,
                            bandwidth_px=0.3, min_refs=3.0):
    """Centroid of a dot's coverage over ``support`` after subtracting the blur tails of the other
    dark regions (a neighbour, the sheet's edge) that reach into it.

    Reference pixels show another region alone: within ``reach_px`` of it and farther than
    ``reach_px + 1`` from every other dark region (this dot included). A region that reaches the
    patch's border (the sheet's edge) is fitted there with a blurred straight edge, or a blurred
    corner of two (:func:`_fit_blurred_edge`), whose coverage and distance ``t`` are then known
    at sub-pixel precision inside the dot's support. Otherwise (a neighbouring dot, or an edge
    neither model fits) its darkness is taken as a function of the smooth signed distance ``t``
    to its pixels (exact for a straight edge along a pixel axis, nearly so for a neighbour),
    measured as a Gaussian-kernel average of ``coverage`` against ``t`` over the reference pixels;
    on the paper's rig that left 0.02-0.03 px on dots beside an edge at 5-15 degrees to the pixel
    axes and at the sheet's corners, which the fitted edge removes (docs/detection.md). The tail
    is subtracted where ``t <= reach_px``; pixels with ``t < _TAIL_ZERO_PX`` (on the other
    region's rim, where its darkness changes fastest and this dot's tail is spent) are set to 0.
    Cutting the support at the other region instead (the Voronoi split) keeps this dot's own tail
    on the far side only and part of the region's tail in: 0.04 px on the paper's rig, where the
    sheet's edge is 2.2 px beyond the outer dots. NaN when, for some pixel to be corrected by the
    kernel average, fewer than ``min_refs`` reference pixels (kernel weight) show that region's
    tail alone (a dot hemmed in by neighbours).

    Parameters
    ----------
    coverage : (h, w) float, coverage of the patch (other dark regions included).
    uu, vv : (h, w) pixel coordinates.
    labels : (h, w) int, connected dark regions (0 = none); ``own_label`` is this dot's.
    support : (h, w) bool, the dot and its blur margin (not cut at other regions).
    reach_px : float, distance within which another region's tail is subtracted, pixels.
    bandwidth_px : float, kernel width in ``t``, pixels.

    Returns
    -------
    (u, v) centroid in pixels, or (NaN, NaN).
    """
    c = np.where(support, coverage, 0.0)
    # a region whose pixels are all farther than _FAR_PX from the support puts no blurred mass on
    # it (the smooth distance's kernel reaches 4 px), so its smooth distance there is > reach_px:
    # when no other region is that near, there is no tail to subtract (the common, costly case)
    to_support = cv2.distanceTransform((~support).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    near = labels[(to_support <= _FAR_PX) & (labels > 0)]
    if not np.any(near != own_label):
        m = c.sum()
        return float((c * uu).sum() / m), float((c * vv).sum() / m)
    all_ids = [k for k in np.unique(labels) if k != 0]
    dist = {k: _smooth_distance_px(labels == k) for k in all_ids}
    ids = [k for k in all_ids if k != own_label and dist[k][support].min() <= reach_px]
    for k in ids:
        nearest_other = np.min([dist[q] for q in all_ids if q != k], axis=0)
        ref = (dist[k] <= reach_px) & (nearest_other > reach_px + 1.0)
        band = ref & (dist[k] >= -reach_px)
        edge = None
        if _reaches_border(labels == k):  # the sheet's edge, not a neighbouring dot
            gv_k, gu_k = np.gradient(dist[k])
            edge = _fit_blurred_edge(coverage[band], uu[band], vv[band], dist[k][band], gu_k[band],
                                     gv_k[band])
        if edge is not None:  # a straight edge: its tail and distance from the fitted erf step
            t_k = _edge_distance_px(edge, uu, vv)
            fill = support & (t_k <= reach_px)
            tail = _edge_coverage(edge, uu[fill], vv[fill])
        else:  # a neighbour, or a bent edge: its tail against the smooth distance to its pixels
            t_k = dist[k]
            fill = support & (t_k <= reach_px)
            w = np.exp(-0.5 * ((t_k[fill][:, None] - t_k[ref][None, :]) / bandwidth_px) ** 2)
            total = w.sum(axis=1)
            if np.any(total < min_refs):
                return np.nan, np.nan
            tail = (w @ coverage[ref]) / total
        c[fill] = np.where(t_k[fill] < _TAIL_ZERO_PX, 0.0, np.clip(c[fill] - tail, 0.0, 1.0))
    m = c.sum()
    return float((c * uu).sum() / m), float((c * vv).sum() / m)


def _refine(gray, u0, v0, a_est, area_range, min_contrast, blur_margin_px):
    """Segment and measure the dark blob at integer peak ``(u0, v0)``; ``(result, None)`` or
    ``(None, reason)``."""
    h, w = gray.shape
    margin = 2 + int(np.ceil(blur_margin_px))
    half = int(np.ceil(2.5 * a_est)) + 3 * margin + 1  # room for neighbours seen whole
    for _ in range(2):
        x0, x1 = max(0, u0 - half), min(w, u0 + half + 1)
        y0, y1 = max(0, v0 - half), min(h, v0 + half + 1)
        patch = gray[y0:y1, x0:x1]
        vv, uu = np.mgrid[y0:y1, x0:x1]
        r_peak = np.hypot(uu - u0, vv - v0)
        dark = np.median(patch[r_peak <= max(1.0, 0.5 * a_est)])
        bright = np.percentile(patch, 90)
        if bright <= 0 or (bright - dark) / bright < min_contrast:
            return None, "low contrast"
        binary = (patch < 0.5 * (dark + bright)).astype(np.uint8)
        _, labels = cv2.connectedComponents(binary, connectivity=8)
        lab_near = labels[r_peak <= max(1.0, 0.5 * a_est)]
        lab_near = lab_near[lab_near > 0]
        if lab_near.size == 0:
            return None, "no dark blob at the peak"
        own_label = np.bincount(lab_near).argmax()
        comp = labels == own_label
        rows_hit, cols_hit = np.any(comp, axis=1), np.any(comp, axis=0)
        on_image_edge = ((y0 == 0 and rows_hit[0]) or (y1 == h and rows_hit[-1])
                         or (x0 == 0 and cols_hit[0]) or (x1 == w and cols_hit[-1]))
        if on_image_edge:
            return None, "cut by the image border"
        if rows_hit[0] or rows_hit[-1] or cols_hit[0] or cols_hit[-1]:
            half *= 2  # the blob is bigger than its template scale suggested: look again, once
            continue
        break
    else:
        return None, "too large"
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1, 2 * margin + 1))
    # not background: dark pixels and the margin around them, and further out (a second margin)
    # pixels still below three quarters of the way to the bright level, i.e. the blur tails of
    # neighbours and of the sheet's edge, which would tilt the background plane
    wide = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (4 * margin + 1, 4 * margin + 1))
    near_dark = cv2.dilate(binary, kernel).astype(bool) | (
        cv2.dilate(binary, wide).astype(bool) & (patch < dark + 0.75 * (bright - dark)))
    # support: within the margin of this blob and nearer to it than to any other dark region (a
    # neighbour, the sheet's edge), so another region's blur tail is not counted as this dot
    dist_comp = cv2.distanceTransform((~comp).astype(np.uint8), cv2.DIST_L2, 3)
    others = binary.astype(bool) & ~comp
    dist_others = cv2.distanceTransform((~others).astype(np.uint8), cv2.DIST_L2, 3) \
        if others.any() else np.full(comp.shape, np.inf, np.float32)
    support = (dist_comp <= margin) & (dist_comp < dist_others)
    bg_pix = ~near_dark
    if bg_pix.sum() < _MIN_BACKGROUND_PX:
        return None, "no background around the blob"
    coef = _fit_background_plane(uu[bg_pix] - u0, vv[bg_pix] - v0, patch[bg_pix])
    background = coef[0] + coef[1] * (uu - u0) + coef[2] * (vv - v0)
    background += _smooth_fill(np.where(bg_pix, patch - background, 0.0), bg_pix, margin)
    if np.any(background[support] <= 0):
        return None, "background not positive"
    ratio = (background - patch) / background
    interior = cv2.erode(comp.astype(np.uint8), kernel).astype(bool)
    kappa = np.median(ratio[interior if interior.any() else comp])
    if kappa < min_contrast:
        return None, "low contrast"
    coverage_all = np.clip(ratio / kappa, 0.0, 1.0)
    coverage = np.where(support, coverage_all, 0.0)
    _, _, area, ellipse = _moments_ellipse(coverage, uu, vv)
    cu, cv = _tail_subtracted_centre(coverage_all, uu, vv, labels, own_label, dist_comp <= margin,
                                     _TAIL_REACH_PX)
    if np.isfinite(cu):
        ellipse = (cu, cv, *ellipse[2:])
    else:  # too few pixels show the other region's tail alone: the centroid over the cut support
        cu, cv = ellipse[:2]
    if not (area_range[0] <= area <= area_range[1]):
        return None, "too small" if area < area_range[0] else "too large"
    fill = area / (np.pi * ellipse[2] * ellipse[3] + 1e-12)
    if not (_ELLIPSE_FILL_RANGE[0] <= fill <= _ELLIPSE_FILL_RANGE[1]):
        return None, "not elliptical"
    return (cu, cv, area, ellipse, kappa), None


def detect_dots(image, radius_range_px=(3.0, 40.0), *, min_score=0.2, min_contrast=0.15,
                blur_margin_px=1.0, near_uv=None, near_radius_px=None) -> Dots:
    """Find dark dots on a bright background with sub-pixel centres.

    Parameters
    ----------
    image : (H, W) or (H, W, 1|3|4) array, uint8 / uint16 / float32 / float64 (BGR order for colour).
    radius_range_px : (float, float)
        Smallest and largest dot radius to look for, pixels (``0 < lo <= hi``). Blobs whose area is
        outside ``[pi (lo/sqrt2)^2, pi (sqrt2 hi)^2]`` are rejected (the paper's size gate).
    min_score : float
        Minimum normalised template response of a candidate (1 = ideal dot).
    min_contrast : float
        Minimum ``(background - dot) / background`` of a dot.
    blur_margin_px : float
        Blur allowance: the centroid includes ``2 + ceil(blur_margin_px)`` pixels around the
        half-contrast blob, and the background is estimated beyond that.
    near_uv : (K, 2) array, optional
        Look only within ``near_radius_px`` of these points (the paper's tracking neighbourhood).
    near_radius_px : float, optional
        Required with ``near_uv``.

    Returns
    -------
    Dots
        Strongest first; ``status`` says why when nothing was found.
    """
    gray = as_gray(image)
    lo, hi = (float(x) for x in radius_range_px)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
        raise ValueError(f"radius_range_px must be (lo, hi) with 0 < lo <= hi, got {radius_range_px}")
    if not (0 < min_contrast < 1 and np.isfinite(min_score) and blur_margin_px >= 0):
        raise ValueError(f"need 0 < min_contrast < 1, a finite min_score and blur_margin_px >= 0, "
                         f"got {min_contrast}, {min_score}, {blur_margin_px}")
    if (near_uv is None) != (near_radius_px is None):
        raise ValueError("near_uv and near_radius_px must be given together")
    if near_radius_px is not None and not near_radius_px > 0:
        raise ValueError(f"near_radius_px must be > 0, got {near_radius_px}")
    cand = _candidates(gray, _radii((lo, hi)), min_score, min_contrast)
    if near_uv is not None:
        near_uv = np.asarray(near_uv, float)
        if near_uv.ndim != 2 or near_uv.shape[1] != 2:
            raise ValueError(f"near_uv must have shape (K, 2), got {near_uv.shape}")
        near_uv = near_uv[np.all(np.isfinite(near_uv), axis=1)]
        if len(near_uv) and len(cand):
            d, _ = cKDTree(near_uv).query(cand[:, :2])
            cand = cand[d <= float(near_radius_px)]
        else:
            cand = cand[:0]
    area_range = (np.pi * lo ** 2 / 2.0, np.pi * 2.0 * hi ** 2)
    out, rejected = [], {}
    accepted_uv, accepted_r = [], []
    for u0, v0, a_est, score in cand:
        if accepted_uv:
            d = np.hypot(*(np.asarray(accepted_uv) - (u0, v0)).T)
            if np.any(d < np.asarray(accepted_r)):
                continue  # this peak lies on a dot already measured
        res, why = _refine(gray, int(u0), int(v0), a_est, area_range, min_contrast, blur_margin_px)
        if res is None:
            rejected[why] = rejected.get(why, 0) + 1
            continue
        cu, cv, area, ellipse, kappa = res
        if accepted_uv and np.any(np.hypot(*(np.asarray(accepted_uv) - (cu, cv)).T)
                                  < np.asarray(accepted_r)):
            continue  # an off-centre peak that led to a dot already measured
        accepted_uv.append((cu, cv))
        accepted_r.append(max(1.0, ellipse[2]))
        out.append((cu, cv, area, *ellipse, kappa, score))
    if not out:
        return Dots(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 5)), np.zeros(0), np.zeros(0),
                    status="no dots found", rejected=rejected)
    a = np.array(out, float)
    return Dots(a[:, 0:2], a[:, 2], a[:, 3:8], a[:, 8], a[:, 9], rejected=rejected)


# -- eccentricity (perspective) bias ------------------------------------------------------------------

def apply_homography(H, xy) -> np.ndarray:
    """Map ``(N, 2)`` points through the ``(3, 3)`` homography ``H``."""
    xy = np.asarray(xy, float)
    p = np.c_[xy, np.ones(len(xy))] @ np.asarray(H, float).T
    return p[:, :2] / p[:, 2:3]


def _check_h_points(H_img_obj, centres_xy, radius):
    H = np.asarray(H_img_obj, float)
    if H.shape != (3, 3) or not np.all(np.isfinite(H)):
        raise ValueError(f"H_img_obj must be a finite (3, 3) array, got shape {H.shape}")
    c = np.asarray(centres_xy, float)
    if c.ndim != 2 or c.shape[1] != 2:
        raise ValueError(f"centres_xy must have shape (N, 2), got {c.shape}")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be > 0, got {radius!r}")
    return H, c


def ellipse_centres_px(H_img_obj, centres_xy, radius) -> np.ndarray:
    """Centres of the image ellipses of circles on the object plane.

    The circle ``|x - c| = r`` has conic ``C``; its image is ``C' = H^-T C H^-1`` and the ellipse
    centre is the pole of the line at infinity, ``C'^-1 e3 ~ H C* H^T e3`` with the dual conic
    ``C* = [[c c^T - r^2 I, c], [c^T, 1]]``. With ``h = H^T e3`` (the third row of ``H``) and
    ``s = h_xy . c + h_z`` this is ``(s H[c; 1] - r^2 H[h_xy; 0])``, in closed form.

    Parameters
    ----------
    H_img_obj : (3, 3) homography from object-plane ``(x, y)`` (target units) to pixels.
    centres_xy : (N, 2) circle centres on the object plane, target units.
    radius : float, circle radius, target units.

    Returns
    -------
    (N, 2) ellipse centres in pixels; NaN where the circle's image is not an ellipse (the circle
    crosses the camera's vanishing line).
    """
    H, c = _check_h_points(H_img_obj, centres_xy, radius)
    h_xy, h_z = H[2, :2], H[2, 2]
    s = c @ h_xy + h_z
    x_centre = np.c_[c, np.ones(len(c))] @ H.T  # H [c; 1], third component = s
    g = H[:, :2] @ h_xy  # H [h_xy; 0]
    num = s[:, None] * x_centre - radius ** 2 * g[None, :]
    ellipse = s ** 2 > radius ** 2 * (h_xy @ h_xy)
    out = num[:, :2] / num[:, 2:3]
    out[~ellipse] = np.nan
    return out


def perspective_bias_px(H_img_obj, centres_xy, radius) -> np.ndarray:
    """``(N, 2)`` ellipse centre minus projected circle centre, pixels.

    A detector that measures the area centroid of a dot (as :func:`detect_dots` does) measures the
    ellipse centre, so ``measured - perspective_bias_px(H, ...)`` estimates the projected centre.
    """
    H, c = _check_h_points(H_img_obj, centres_xy, radius)
    return ellipse_centres_px(H, c, radius) - apply_homography(H, c)


def ellipse_to_conic(ellipse) -> np.ndarray:
    """``(3, 3)`` conic matrix (``x^T C x = 0`` on the boundary, negative inside) of an ellipse
    ``(u, v, semi_major, semi_minor, angle_deg)`` as returned in :attr:`Dots.ellipses`."""
    u, v, a, b, angle = (float(x) for x in ellipse)
    if not (a > 0 and b > 0):
        raise ValueError(f"ellipse semi-axes must be > 0, got {a}, {b}")
    t = np.radians(angle)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    Q = R @ np.diag([1.0 / a ** 2, 1.0 / b ** 2]) @ R.T
    centre = np.array([u, v])
    C = np.zeros((3, 3))
    C[:2, :2] = Q
    C[:2, 2] = C[2, :2] = -Q @ centre
    C[2, 2] = centre @ Q @ centre - 1.0
    return C
