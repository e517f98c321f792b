"""Point-feature tracking through an image sequence: the monotonicity operator and pyramidal KLT.

Both trackers take a sequence of grayscale images and return a :class:`TrackingResult` whose
``tracks`` are the flat arrays of :class:`reconstruct.features.tracks.Tracks` (``frame (N,)``, ``track (N,)``,
``uv (N, 2)`` in pixels, origin at the centre of the top-left pixel). A track never has gaps: it
ends at the first frame where its feature is not found again.

**Monotonicity tracker** (Szeliski & Kang 1993, section 6, after Kories & Zimmermann 1986):

1. Band-pass filter: difference of Gaussians ``G(sigma_low_px) * I - G(sigma_high_px) * I``.
2. Monotonicity operator: for each pixel, the number of its 8 neighbours that are darker by more
   than the deadband ``n_dead`` (its *class*, 0..8), and likewise the number that are brighter.
   Differences within ``±n_dead`` are ignored.
3. Feature pixels are those of an extreme class: a *bright* pixel has at least
   ``8 - class_slack`` neighbours significantly darker and none significantly brighter; a *dark*
   pixel the reverse. (``class_slack = 0`` is the strict class 8 / class 0. A peak that falls
   between pixels leaves two or three near-equal pixels at its top whose mutual differences lie in
   the deadband, so the strict classes miss it; a slack of a few classes keeps it.)
4. 8-connected feature pixels of one polarity form a blob. A blob is dropped if it is larger than
   ``max_blob_px``, or if the quadratic through the 3×3 band-passed values at its extreme pixel has
   no definite extremum of the blob's polarity or principal curvatures more than
   ``max_curvature_ratio`` apart (edges and ridges). A blob's position is its centroid (the paper),
   or, with ``subpixel=True`` (default, beyond the paper), that quadratic's vertex, kept only if it
   lies within one pixel.
5. Linking (the paper names no rule): each track's next position is predicted by pyramidal
   Lucas–Kanade flow of the image at its last position (``predict="flow"``, the default), which
   follows steps larger than the blob spacing, or from its last velocity (zero for a new track;
   ``predict="velocity"``, nearest-neighbour linking); a prediction and a blob of the same
   polarity are joined if each is the other's nearest within ``max_disp_px``. Unmatched blobs
   start new tracks.

**KLT tracker**: OpenCV's Shi–Tomasi corners (``goodFeaturesToTrack``, on whole pixels:
``cornerSubPix`` is not used because on blob-like features it walks up to 3 px off the centre),
then pyramidal Lucas–Kanade (``calcOpticalFlowPyrLK``) forward and backward; a point is kept where
both directions succeed, the forward-backward distance is below ``max_fb_px`` and the point is
inside the image. New corners are detected in every frame away from the points being tracked.

**Jump split** (both trackers, ``max_accel_px``, beyond the paper): a point turning on a turntable
moves smoothly in the image, so a track is cut between frames ``k`` and ``k + 1`` where its second
difference ``|uv[k+1] - 2 uv[k] + uv[k-1]|`` exceeds ``max_accel_px``: a switch to another
feature leaves two such jumps, and the pieces are kept as separate tracks (if ``min_length``
long). ``None`` turns the split off.

Images are 2D ``uint8`` arrays or float arrays of gray levels in ``[0, 255]`` (``n_dead`` is in those
units, after band-pass filtering); all of one shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree
from tqdm import tqdm

from reconstruct.features.tracks import Tracks
from reconstruct.geometry.status import NO_FEATURES, NO_TRACKS, OK, TOO_FEW_FRAMES, Outcome

BRIGHT, DARK = 1, -1
FLOW_LEVELS = 3  # pyramid levels of the monotonicity tracker's flow prediction
_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


@dataclass(frozen=True)
class TrackingResult(Outcome):
    """The output of a tracker.

    Attributes
    ----------
    tracks : Tracks
        The observations; empty when ``status != "ok"``.
    status : {"ok", "too_few_frames", "no_features", "no_tracks"}
        ``"ok"`` when at least one track was found; otherwise why not.
    message : str
        One human-readable line.
    n_features : (n_frames,) int64
        Features found in each frame (blobs, or corners tracked plus detected), before linking.
    options : MonotonicityOptions or KltOptions
        The settings the tracker ran with.
    """

    tracks: Tracks
    status: str
    message: str
    n_features: np.ndarray
    options: object

    @property
    def usable(self) -> bool:
        return self.status == OK


# -- input checks -------------------------------------------------------------------------------------
def _check_images(images) -> list[np.ndarray]:
    """Validate a sequence of grayscale images and return them as a list of 2D arrays."""
    if isinstance(images, np.ndarray):
        if images.ndim != 3:
            raise ValueError(f"images must be a sequence of 2D arrays or an array (n_frames, H, W), "
                             f"got an array of shape {images.shape}")
        images = list(images)
    else:
        images = list(images)
    if not images:
        raise ValueError("images must hold at least one image, got none")
    shape = None
    out = []
    for k, img in enumerate(images):
        img = np.asarray(img)
        if img.ndim != 2:
            raise ValueError(f"image {k} must be 2D grayscale (H, W), got shape {img.shape}")
        if min(img.shape) < 3:
            raise ValueError(f"image {k} must be at least 3×3 pixels, got {img.shape}")
        if shape is None:
            shape = img.shape
        elif img.shape != shape:
            raise ValueError(f"all images must have one shape: image 0 is {shape}, image {k} is "
                             f"{img.shape}")
        if img.dtype != np.uint8:
            if not (np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)):
                raise ValueError(f"image {k} must be uint8 or float gray levels, got dtype {img.dtype}")
            if not np.all(np.isfinite(img)):
                raise ValueError(f"image {k} must hold finite gray levels, got NaN or inf")
            if img.min() < 0 or img.max() > 255:
                raise ValueError(f"image {k} must hold gray levels in [0, 255], got range "
                                 f"[{img.min()}, {img.max()}]")
        out.append(img)
    return out


def _progress(n_frames: int, progress: bool, desc: str):
    # disable=None: a bar on a terminal only, never into a log
    return tqdm(total=n_frames, disable=None if progress else True, desc=desc, unit="frame")


def _as_uint8(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    return np.round(image).astype(np.uint8)


def _lk(prev8, next8, uv: np.ndarray, win_size: int, max_level: int, min_eig: float = 1e-3):
    """Lucas–Kanade flow of ``uv`` from ``prev8`` to ``next8``: ``(new_uv (M, 2), ok (M,))``."""
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-3)
    new, status, _ = cv2.calcOpticalFlowPyrLK(
        prev8, next8, uv.astype(np.float32).reshape(-1, 1, 2), None,
        winSize=(win_size, win_size), maxLevel=max_level,
        criteria=criteria, minEigThreshold=min_eig)
    return new.reshape(-1, 2).astype(np.float64), status.reshape(-1).astype(bool)


# -- the monotonicity operator --------------------------------------------------------------------------
def bandpass(image: np.ndarray, sigma_low_px: float, sigma_high_px: float) -> np.ndarray:
    """Difference-of-Gaussians band-pass filter.

    Parameters
    ----------
    image : (H, W) array of gray levels.
    sigma_low_px, sigma_high_px : float
        Standard deviations in pixels of the narrow and the wide Gaussian, ``0 < low < high``.

    Returns
    -------
    (H, W) float32
        ``G(sigma_low_px) * image - G(sigma_high_px) * image`` (mirror boundary), in gray levels.
    """
    f = np.asarray(image, dtype=np.float32)
    low = cv2.GaussianBlur(f, (0, 0), sigma_low_px, borderType=cv2.BORDER_REFLECT)
    high = cv2.GaussianBlur(f, (0, 0), sigma_high_px, borderType=cv2.BORDER_REFLECT)
    return low - high


def bandpass_noise_gain(sigma_low_px: float, sigma_high_px: float) -> float:
    """Standard deviation of :func:`bandpass` output per unit of white pixel noise.

    For continuous Gaussians ``g_a, g_b`` the variance is ``∫ (g_a - g_b)^2 =
    1/(4π a²) + 1/(4π b²) - 1/(π (a² + b²))``; sampling makes it exact to a few percent for
    ``sigma_low_px >= 1``.

    Parameters
    ----------
    sigma_low_px, sigma_high_px : float, pixels.

    Returns
    -------
    float
        Noise gain (dimensionless): filtered noise std = gain × image noise std.
    """
    a2, b2 = sigma_low_px ** 2, sigma_high_px ** 2
    return float(np.sqrt(1 / (4 * np.pi * a2) + 1 / (4 * np.pi * b2) - 1 / (np.pi * (a2 + b2))))


def deadband_for_noise(noise_gray: float, sigma_low_px: float, sigma_high_px: float,
                       n_sigma: float = 3.0) -> float:
    """A deadband ``n_dead`` of ``n_sigma`` standard deviations of the band-passed image noise.

    Parameters
    ----------
    noise_gray : float
        Image noise standard deviation, gray levels.
    sigma_low_px, sigma_high_px : float
        The band-pass Gaussians, pixels.
    n_sigma : float
        How many filtered-noise standard deviations.

    Returns
    -------
    float
        ``n_dead`` in band-passed gray levels.
    """
    return float(n_sigma * noise_gray * bandpass_noise_gain(sigma_low_px, sigma_high_px))


def monotonicity_classes(filtered: np.ndarray, n_dead: float) -> tuple[np.ndarray, np.ndarray]:
    """The monotonicity operator with a deadband.

    Parameters
    ----------
    filtered : (H, W) float array, the band-passed image.
    n_dead : float
        Deadband in gray levels: a neighbour counts as darker (brighter) only if the difference
        exceeds ``n_dead``.

    Returns
    -------
    n_darker, n_brighter : (H, W) int8
        For each pixel, how many of its 8 neighbours are darker, respectively brighter, by more than
        ``n_dead``. ``n_darker`` is the pixel's class (0..8). Border pixels, which lack neighbours,
        are ``-1`` in both.
    """
    b = np.asarray(filtered, dtype=np.float32)
    h, w = b.shape
    centre = b[1:-1, 1:-1]
    darker = np.zeros(centre.shape, np.int8)
    brighter = np.zeros(centre.shape, np.int8)
    for di, dj in _NEIGHBOURS:
        neighbour = b[1 + di:h - 1 + di, 1 + dj:w - 1 + dj]
        darker += centre - neighbour > n_dead
        brighter += neighbour - centre > n_dead
    n_darker = np.full((h, w), -1, np.int8)
    n_brighter = np.full((h, w), -1, np.int8)
    n_darker[1:-1, 1:-1] = darker
    n_brighter[1:-1, 1:-1] = brighter
    return n_darker, n_brighter


def quadratic_vertex(filtered: np.ndarray, rows: np.ndarray, cols: np.ndarray):
    """Vertex of the quadratic through the 3×3 neighbourhood of interior pixels.

    The quadratic ``b + g·d + ½ dᵀ H d`` takes its gradient and Hessian from central differences
    of the 3×3 values; its vertex is ``d = -H⁻¹ g``.

    Parameters
    ----------
    filtered : (H, W) float array.
    rows, cols : (M,) int arrays of interior pixels (``1 <= row <= H-2``, ``1 <= col <= W-2``).

    Returns
    -------
    uv : (M, 2) float64
        Vertex ``(u, v)`` in pixels (NaN where ``H`` is singular).
    hessian : (M, 2, 2) float64
        ``[[b_uu, b_uv], [b_uv, b_vv]]`` at each pixel.
    """
    b = np.asarray(filtered, dtype=np.float64)
    r, c = np.asarray(rows), np.asarray(cols)

    def at(dr, dc):
        return b[r + dr, c + dc]

    g_u = 0.5 * (at(0, 1) - at(0, -1))
    g_v = 0.5 * (at(1, 0) - at(-1, 0))
    h_uu = at(0, 1) - 2.0 * at(0, 0) + at(0, -1)
    h_vv = at(1, 0) - 2.0 * at(0, 0) + at(-1, 0)
    h_uv = 0.25 * (at(1, 1) - at(1, -1) - at(-1, 1) + at(-1, -1))
    det = h_uu * h_vv - h_uv ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        du = -(h_vv * g_u - h_uv * g_v) / det
        dv = -(h_uu * g_v - h_uv * g_u) / det
    uv = np.column_stack([c + du, r + dv])
    uv[det == 0] = np.nan
    hessian = np.stack([np.stack([h_uu, h_uv], -1), np.stack([h_uv, h_vv], -1)], -2)
    return uv, hessian


@dataclass(frozen=True)
class MonotonicityOptions:
    """Settings of :func:`track_monotonicity` (see the module docstring for their roles).

    Attributes
    ----------
    sigma_low_px, sigma_high_px : float
        Band-pass Gaussians in pixels, ``0 < low < high``.
    n_dead : float
        Deadband in band-passed gray levels, ``>= 0``; about 3× the noise of the filtered image.
    class_slack : int
        How many classes short of 8 (or 0) a feature pixel may be, ``0..7``.
    max_blob_px : int
        Largest blob kept, in pixels, ``>= 1``.
    max_curvature_ratio : float
        Largest ratio of the principal curvatures of the band-passed image at a blob, ``>= 1``;
        rejects blobs on edges and ridges (the test of SIFT's edge response).
    polarity : {"both", "bright", "dark"}
        Which extreme classes to track (class 8 side, class 0 side, or both).
    subpixel : bool
        Quadratic vertex (True) or plain blob centroid (False).
    max_disp_px : float
        Largest distance between a track's prediction and its next blob, pixels, ``> 0``. The
        flow predicts to a pixel or two; with ``predict="velocity"`` it must exceed the motion of
        a new track's first step.
    min_length : int
        Shortest track kept, in frames, ``>= 2``. Tracks of 2–3 frames pin their point's depth
        only loosely and carry most of a reconstruction's 3D error.
    predict : {"flow", "velocity"}
        How a track's next position is predicted: pyramidal Lucas–Kanade flow of the image
        (window ``flow_win_px``, 3 pyramid levels; the last velocity where the flow fails), or its
        last velocity (zero for a new track).
    flow_win_px : int
        Lucas–Kanade window for ``predict="flow"``, pixels, odd ``>= 5``.
    max_accel_px : float or None
        Jump split (module docstring), pixels, ``> 0``; None: off.
    """

    sigma_low_px: float = 1.0
    sigma_high_px: float = 4.0
    n_dead: float = 2.0
    class_slack: int = 3
    max_blob_px: int = 9
    max_curvature_ratio: float = 4.0
    polarity: str = "both"
    subpixel: bool = True
    max_disp_px: float = 2.0
    min_length: int = 4
    predict: str = "flow"
    flow_win_px: int = 21
    max_accel_px: float | None = None

    def __post_init__(self):
        if not (0 < self.sigma_low_px < self.sigma_high_px):
            raise ValueError(f"need 0 < sigma_low_px < sigma_high_px, got {self.sigma_low_px} and "
                             f"{self.sigma_high_px}")
        if not (np.isfinite(self.n_dead) and self.n_dead >= 0):
            raise ValueError(f"n_dead must be finite and >= 0 (gray levels), got {self.n_dead}")
        if not (0 <= self.class_slack <= 7):
            raise ValueError(f"class_slack must be in 0..7, got {self.class_slack}")
        if self.max_blob_px < 1:
            raise ValueError(f"max_blob_px must be >= 1, got {self.max_blob_px}")
        if self.polarity not in ("both", "bright", "dark"):
            raise ValueError(f"polarity must be 'both', 'bright' or 'dark', got {self.polarity!r}")
        if not self.max_curvature_ratio >= 1:
            raise ValueError(f"max_curvature_ratio must be >= 1, got {self.max_curvature_ratio}")
        if not (np.isfinite(self.max_disp_px) and self.max_disp_px > 0):
            raise ValueError(f"max_disp_px must be finite and > 0 (pixels), got {self.max_disp_px}")
        if self.min_length < 2:
            raise ValueError(f"min_length must be >= 2 frames, got {self.min_length}")
        if self.predict not in ("velocity", "flow"):
            raise ValueError(f"predict must be 'velocity' or 'flow', got {self.predict!r}")
        if self.flow_win_px < 5 or self.flow_win_px % 2 == 0:
            raise ValueError(f"flow_win_px must be odd and >= 5, got {self.flow_win_px}")
        _check_max_accel(self.max_accel_px)


def _check_max_accel(max_accel_px) -> None:
    if max_accel_px is not None and not (np.isfinite(max_accel_px) and max_accel_px > 0):
        raise ValueError(f"max_accel_px must be None or finite and > 0 (pixels), got {max_accel_px}")


def _blob_positions(filtered, mask, polarity, options: MonotonicityOptions) -> np.ndarray:
    """Positions ``(M, 2)`` of the kept blobs of one polarity.

    A blob is kept if it has at most ``max_blob_px`` pixels and the 3×3 quadratic at its extreme
    pixel has a definite extremum of the blob's polarity whose principal curvatures differ by at
    most ``max_curvature_ratio`` (edges and ridges of the band-passed image fail this).
    """
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), bool))
    if n == 0:
        return np.zeros((0, 2))
    index = np.arange(1, n + 1)
    size = ndimage.sum_labels(np.ones_like(filtered), labels, index)
    extreme = np.array(ndimage.maximum_position(polarity * filtered, labels, index)).reshape(-1, 2)
    vertex, hessian = quadratic_vertex(filtered, extreme[:, 0], extreme[:, 1])
    curvature = np.sort(np.abs(np.linalg.eigvalsh(hessian)), axis=1)
    definite = (np.linalg.det(hessian) > 0) & (polarity * hessian[:, 0, 0] < 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        round_enough = curvature[:, 1] <= options.max_curvature_ratio * curvature[:, 0]
    keep = (size <= options.max_blob_px) & definite & round_enough
    if options.subpixel:
        near = np.all(np.abs(vertex - extreme[:, ::-1]) <= 1.0, axis=1)
        return vertex[keep & near]
    rc = np.array(ndimage.center_of_mass(np.ones_like(filtered), labels, index)).reshape(-1, 2)
    return rc[keep][:, ::-1].astype(np.float64)


def detect_monotonicity_features(image, options: MonotonicityOptions = MonotonicityOptions()):
    """Blobs of the extreme monotonicity classes in one image.

    Parameters
    ----------
    image : (H, W) array of gray levels.
    options : MonotonicityOptions

    Returns
    -------
    uv : (M, 2) float64
        Blob positions in pixels.
    polarity : (M,) int8
        ``+1`` for bright blobs (class 8 side), ``-1`` for dark ones (class 0 side).
    """
    filtered = bandpass(image, options.sigma_low_px, options.sigma_high_px)
    n_darker, n_brighter = monotonicity_classes(filtered, options.n_dead)
    need = 8 - options.class_slack
    none = np.zeros((0, 2))
    bright = none if options.polarity == "dark" else \
        _blob_positions(filtered, (n_darker >= need) & (n_brighter == 0), BRIGHT, options)
    dark = none if options.polarity == "bright" else \
        _blob_positions(filtered, (n_brighter >= need) & (n_darker == 0), DARK, options)
    polarity = np.concatenate([np.full(len(bright), BRIGHT), np.full(len(dark), DARK)])
    return np.concatenate([bright, dark]), polarity.astype(np.int8)


def _mutual_nearest(predicted: np.ndarray, found: np.ndarray, max_dist: float):
    """Index pairs ``(i, j)`` where ``found[j]`` and ``predicted[i]`` are each other's nearest."""
    if len(predicted) == 0 or len(found) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    _, j_of_i = cKDTree(found).query(predicted, distance_upper_bound=max_dist)
    _, i_of_j = cKDTree(predicted).query(found, distance_upper_bound=max_dist)
    i = np.flatnonzero(j_of_i < len(found))
    j = j_of_i[i]
    mutual = i_of_j[j] == i
    return i[mutual], j[mutual]


def split_at_jumps(frame: np.ndarray, track: np.ndarray, uv: np.ndarray,
                   max_accel_px: float) -> np.ndarray:
    """Track ids after cutting every track where its image acceleration jumps.

    A track is cut between observations ``k`` and ``k + 1`` (consecutive frames) where
    ``|uv[k+1] - 2 uv[k] + uv[k-1]| > max_accel_px``.

    Parameters
    ----------
    frame, track : (N,) int arrays; uv : (N, 2) float, pixels.
    max_accel_px : float, pixels per frame², ``> 0``.

    Returns
    -------
    (N,) int64
        New track ids, ``0..``, one per piece (the order of the pieces is that of the sorted
        ``(track, frame)`` pairs).
    """
    frame, track, uv = np.asarray(frame), np.asarray(track), np.asarray(uv, float)
    if frame.shape != track.shape or frame.ndim != 1 or uv.shape != (frame.size, 2):
        raise ValueError(f"need frame (N,), track (N,) and uv (N, 2), got {frame.shape}, "
                         f"{track.shape} and {uv.shape}")
    _check_max_accel(max_accel_px)
    order = np.lexsort((frame, track))
    f, t, p = frame[order], track[order], uv[order]
    consecutive = (t[2:] == t[:-2]) & (f[2:] - f[:-2] == 2)
    accel = np.linalg.norm(p[2:] - 2.0 * p[1:-1] + p[:-2], axis=1)
    cut_after = np.zeros(f.size, bool)
    cut_after[1:-1] = consecutive & (accel > max_accel_px)
    starts = np.ones(f.size, bool)
    starts[1:] = (t[1:] != t[:-1]) | cut_after[:-1]
    out = np.empty(f.size, np.int64)
    out[order] = np.cumsum(starts) - 1
    return out


def _finish(frames, ids, uvs, n_features, options, n_frames: int) -> TrackingResult:
    """Assemble rows, split tracks at jumps, drop short tracks, renumber ids by first appearance,
    and set the status."""
    n_features = np.asarray(n_features, np.int64)
    min_length = options.min_length
    if n_frames < 2:
        return TrackingResult(Tracks.empty(), TOO_FEW_FRAMES,
                              f"{n_frames} frame: tracking needs at least 2", n_features, options)
    if n_features.sum() == 0:
        return TrackingResult(Tracks.empty(), NO_FEATURES, "no features were found in any frame",
                              n_features, options)
    frame = np.concatenate(frames).astype(np.int64)
    track = np.concatenate(ids).astype(np.int64)
    uv = np.concatenate(uvs).reshape(-1, 2)
    if options.max_accel_px is not None:
        track = split_at_jumps(frame, track, uv, options.max_accel_px)
    ids_all, first, counts = np.unique(track, return_index=True, return_counts=True)
    long_enough = counts[np.searchsorted(ids_all, track)] >= min_length
    frame, track, uv = frame[long_enough], track[long_enough], uv[long_enough]
    if frame.size == 0:
        return TrackingResult(Tracks.empty(), NO_TRACKS,
                              f"features were found but none was followed for {min_length} frames",
                              n_features, options)
    kept_ids = np.unique(track)
    kept_first = first[np.searchsorted(ids_all, kept_ids)]
    new_id = np.empty(kept_ids.size, np.int64)
    new_id[np.argsort(kept_first, kind="stable")] = np.arange(kept_ids.size)
    track = new_id[np.searchsorted(kept_ids, track)]
    tracks = Tracks(frame, track, uv).sorted()
    return TrackingResult(tracks, OK, f"{tracks.n_tracks} tracks, {len(tracks)} observations",
                          n_features, options)


def track_monotonicity(images, options: MonotonicityOptions = MonotonicityOptions(),
                       progress: bool = False) -> TrackingResult:
    """Track monotonicity-operator blobs through an image sequence.

    Parameters
    ----------
    images : sequence of (H, W) arrays, or (n_frames, H, W) array
        ``uint8`` or float gray levels in ``[0, 255]``. Frame ``k`` of the result is ``images[k]``.
    options : MonotonicityOptions
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    TrackingResult
        Status ``"ok"`` with the tracks, or the reason there are none.
    """
    if not isinstance(options, MonotonicityOptions):
        raise ValueError(f"options must be MonotonicityOptions, got {type(options).__name__}")
    images = _check_images(images)
    images8 = [_as_uint8(img) for img in images] if options.predict == "flow" else None
    frames, ids, uvs, n_features = [], [], [], []
    last_uv = np.zeros((0, 2))
    last_vel = np.zeros((0, 2))
    last_pol = np.zeros(0, np.int8)
    last_id = np.zeros(0, np.int64)
    next_id = 0
    with _progress(len(images), progress, "monotonicity") as bar:
        for f, image in enumerate(images):
            uv, pol = detect_monotonicity_features(image, options)
            track_id = np.full(len(uv), -1, np.int64)
            vel = np.zeros_like(uv)
            predicted = last_uv + last_vel
            if images8 is not None and f > 0 and len(last_uv):
                flow, ok = _lk(images8[f - 1], images8[f], last_uv, options.flow_win_px, FLOW_LEVELS)
                predicted[ok] = flow[ok]
            for p in (BRIGHT, DARK):
                a, b = np.flatnonzero(last_pol == p), np.flatnonzero(pol == p)
                i, j = _mutual_nearest(predicted[a], uv[b], options.max_disp_px)
                track_id[b[j]] = last_id[a[i]]
                vel[b[j]] = uv[b[j]] - last_uv[a[i]]
            new = track_id < 0
            track_id[new] = next_id + np.arange(new.sum())
            next_id += int(new.sum())
            frames.append(np.full(len(uv), f))
            ids.append(track_id)
            uvs.append(uv)
            n_features.append(len(uv))
            last_uv, last_vel, last_pol, last_id = uv, vel, pol, track_id
            bar.update()
    return _finish(frames, ids, uvs, n_features, options, len(images))


# -- KLT ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class KltOptions:
    """Settings of :func:`track_klt`.

    Attributes
    ----------
    max_corners : int
        Most points tracked at once, ``>= 1``.
    quality_level : float
        Shi–Tomasi threshold relative to the strongest corner, in ``(0, 1)``.
    min_distance_px : float
        Smallest distance between corners, pixels, ``>= 1``.
    block_size : int
        Shi–Tomasi window, pixels, odd ``>= 3``.
    win_size : int
        Lucas–Kanade window, pixels, odd ``>= 5``.
    max_level : int
        Pyramid levels above the image, ``>= 0``.
    max_fb_px : float
        Largest forward-backward distance, pixels, ``> 0``.
    min_eig : float
        Lucas–Kanade's minimum-eigenvalue threshold (OpenCV ``minEigThreshold``), ``> 0``.
    min_length : int
        Shortest track kept, frames, ``>= 2``.
    max_accel_px : float or None
        Jump split (module docstring), pixels, ``> 0``; None: off.
    """

    max_corners: int = 500
    quality_level: float = 0.05
    min_distance_px: float = 7.0
    block_size: int = 5
    win_size: int = 15
    max_level: int = 2
    max_fb_px: float = 0.5
    min_eig: float = 1e-3
    min_length: int = 2
    max_accel_px: float | None = None

    def __post_init__(self):
        if self.max_corners < 1:
            raise ValueError(f"max_corners must be >= 1, got {self.max_corners}")
        if not (0 < self.quality_level < 1):
            raise ValueError(f"quality_level must lie in (0, 1), got {self.quality_level}")
        if not self.min_distance_px >= 1:
            raise ValueError(f"min_distance_px must be >= 1, got {self.min_distance_px}")
        if self.block_size < 3 or self.block_size % 2 == 0:
            raise ValueError(f"block_size must be odd and >= 3, got {self.block_size}")
        if self.win_size < 5 or self.win_size % 2 == 0:
            raise ValueError(f"win_size must be odd and >= 5, got {self.win_size}")
        if self.max_level < 0:
            raise ValueError(f"max_level must be >= 0, got {self.max_level}")
        if not (np.isfinite(self.max_fb_px) and self.max_fb_px > 0):
            raise ValueError(f"max_fb_px must be finite and > 0 (pixels), got {self.max_fb_px}")
        if not (np.isfinite(self.min_eig) and self.min_eig > 0):
            raise ValueError(f"min_eig must be finite and > 0, got {self.min_eig}")
        if self.min_length < 2:
            raise ValueError(f"min_length must be >= 2 frames, got {self.min_length}")
        _check_max_accel(self.max_accel_px)


def _detect_corners(image8: np.ndarray, existing_uv: np.ndarray, options: KltOptions) -> np.ndarray:
    """Shi–Tomasi corners ``(M, 2)`` at least ``min_distance_px`` from ``existing_uv``.

    Corners are detected in the whole image, so ``quality_level`` stays relative to the image's
    strongest corner (with a mask over the tracked points it would be relative to the strongest
    *untracked* one, and noise would pass), then those near tracked points are dropped.
    """
    budget = options.max_corners - len(existing_uv)
    if budget <= 0:
        return np.zeros((0, 2))
    corners = cv2.goodFeaturesToTrack(image8, options.max_corners, options.quality_level,
                                      options.min_distance_px, blockSize=options.block_size)
    if corners is None:
        return np.zeros((0, 2))
    corners = corners.reshape(-1, 2).astype(np.float64)
    if len(existing_uv):
        d, _ = cKDTree(existing_uv).query(corners)
        corners = corners[d >= options.min_distance_px]
    return corners[:budget]


def _inside(uv: np.ndarray, shape) -> np.ndarray:
    h, w = shape
    return ((uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5))


def track_klt(images, options: KltOptions = KltOptions(), progress: bool = False) -> TrackingResult:
    """Track Shi–Tomasi corners with pyramidal Lucas–Kanade and a forward-backward check.

    Parameters
    ----------
    images : sequence of (H, W) arrays, or (n_frames, H, W) array
        ``uint8`` or float gray levels in ``[0, 255]`` (floats are rounded to ``uint8``).
    options : KltOptions
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    TrackingResult
        Status ``"ok"`` with the tracks, or the reason there are none.
    """
    if not isinstance(options, KltOptions):
        raise ValueError(f"options must be KltOptions, got {type(options).__name__}")
    images = [_as_uint8(img) for img in _check_images(images)]
    frames, ids, uvs, n_features = [], [], [], []
    uv = np.zeros((0, 2))
    track_id = np.zeros(0, np.int64)
    next_id = 0
    prev = None
    with _progress(len(images), progress, "klt") as bar:
        for f, image in enumerate(images):
            if prev is not None and len(uv):
                lk = (options.win_size, options.max_level, options.min_eig)
                fwd, ok_fwd = _lk(prev, image, uv, *lk)
                back, ok_back = _lk(image, prev, fwd, *lk)
                fb = np.linalg.norm(back - uv, axis=1)
                keep = ok_fwd & ok_back & (fb < options.max_fb_px) & _inside(fwd, image.shape)
                uv, track_id = fwd[keep], track_id[keep]
            new = _detect_corners(image, uv, options)
            uv = np.concatenate([uv, new])
            track_id = np.concatenate([track_id, next_id + np.arange(len(new))])
            next_id += len(new)
            frames.append(np.full(len(uv), f))
            ids.append(track_id.copy())
            uvs.append(uv.copy())
            n_features.append(len(uv))
            prev = image
            bar.update()
    return _finish(frames, ids, uvs, n_features, options, len(images))


# -- scoring against ground truth -------------------------------------------------------------------
@dataclass(frozen=True)
class TrackScore:
    """How well found tracks follow true ones (see :func:`score_tracks`).

    Attributes
    ----------
    rms_px : float
        RMS distance in pixels between matched observations and their true positions.
    rms_offset_free_px : float
        The same after removing each matched track's mean offset from its true track, with ``n - 1``
        degrees of freedom per track: the drift and jitter of a tracker that follows a patch a
        constant distance away from the true point (KLT started on a whole pixel).
    fraction_tracked : float
        Fraction of true tracks (with at least 2 observations) that some found track follows.
    mean_length : float
        Mean length in frames of the found tracks that follow a true one.
    n_matched, n_found, n_true : int
        Found tracks that follow a true one; found tracks; true tracks with at least 2 observations.
    n_wrong_obs : int
        Observations of matched tracks farther than ``max_dist_px`` from their true point (excluded
        from ``rms_px``; a switch to another feature or a drift).
    """

    rms_px: float
    rms_offset_free_px: float
    fraction_tracked: float
    mean_length: float
    n_matched: int
    n_found: int
    n_true: int
    n_wrong_obs: int


def score_tracks(found: Tracks, truth: Tracks, max_dist_px: float = 1.5) -> TrackScore:
    """Match found tracks to true ones and measure their accuracy.

    Each found observation is paired with the nearest true observation of its frame; a found track
    follows the true track that most of its observations pair with within ``max_dist_px``, if that
    is a majority. RMS is over the observations of matched tracks that lie within ``max_dist_px`` of
    that true track's position in the same frame.

    Parameters
    ----------
    found, truth : Tracks
    max_dist_px : float
        Largest distance in pixels for an observation to count as on its true point, ``> 0``.
    """
    if not (isinstance(found, Tracks) and isinstance(truth, Tracks)):
        raise ValueError("found and truth must both be Tracks")
    if not max_dist_px > 0:
        raise ValueError(f"max_dist_px must be > 0, got {max_dist_px}")
    true_lengths = truth.track_lengths()
    n_true = sum(1 for c in true_lengths.values() if c >= 2)
    nearest = np.full(len(found), -1, np.int64)
    for f in np.unique(found.frame):
        fi, ti = np.flatnonzero(found.frame == f), np.flatnonzero(truth.frame == f)
        if ti.size:
            d, k = cKDTree(truth.uv[ti]).query(found.uv[fi], distance_upper_bound=max_dist_px)
            nearest[fi[np.isfinite(d)]] = truth.track[ti[k[np.isfinite(d)]]]
    truth_pos = {(int(f), int(t)): uv for f, t, uv in zip(truth.frame, truth.track, truth.uv)}
    sq_error, sq_spread, dof, lengths, followed, n_wrong = [], [], 0, [], set(), 0
    for t in np.unique(found.track):
        rows = np.flatnonzero(found.track == t)
        hits = nearest[rows][nearest[rows] >= 0]
        if hits.size == 0:
            continue
        ids, counts = np.unique(hits, return_counts=True)
        best = ids[np.argmax(counts)]
        if counts.max() * 2 <= rows.size:
            continue
        followed.add(int(best))
        lengths.append(rows.size)
        errors = []
        for k in rows:
            true_uv = truth_pos.get((int(found.frame[k]), int(best)))
            e = None if true_uv is None else found.uv[k] - true_uv
            if e is not None and np.linalg.norm(e) <= max_dist_px:
                errors.append(e)
            else:
                n_wrong += 1
        errors = np.array(errors).reshape(-1, 2)
        sq_error.append(np.sum(errors ** 2))
        sq_spread.append(np.sum((errors - errors.mean(axis=0)) ** 2) if len(errors) else 0.0)
        dof += max(len(errors) - 1, 0)
    followed &= {t for t, c in true_lengths.items() if c >= 2}
    n_err = sum(lengths) - n_wrong
    rms = float(np.sqrt(np.sum(sq_error) / n_err)) if n_err else float("nan")
    rms_free = float(np.sqrt(np.sum(sq_spread) / dof)) if dof else float("nan")
    return TrackScore(rms_px=rms, rms_offset_free_px=rms_free,
                      fraction_tracked=len(followed) / n_true if n_true else float("nan"),
                      mean_length=float(np.mean(lengths)) if lengths else 0.0,
                      n_matched=len(lengths), n_found=found.n_tracks, n_true=n_true,
                      n_wrong_obs=n_wrong)
