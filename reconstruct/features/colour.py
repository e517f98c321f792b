"""Colour of the reconstructed points, from the images they were seen in.

A point's colour is the per-channel **median** of the image colour at its observations (the pixel
values bilinearly interpolated at the observed ``(u, v)``, origin at the centre of the top-left
pixel: docs/conventions.md). The median over the frames a point is seen in ignores the few frames
where a highlight, a shadow or a neighbouring feature lies under the observation. Grey images give
grey colours (``R = G = B``).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

#: the colour of a point without an observation in use (PLY and COLMAP need one).
NO_COLOUR = (128, 128, 128)


def read_colour_image(path) -> np.ndarray:
    """An ``(H, W, 3)`` uint8 RGB image (a grey file gives three equal channels).

    Raises
    ------
    ValueError
        The file cannot be decoded as an image.
    """
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        bgr = cv2.imread(str(Path(path)), cv2.IMREAD_COLOR)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if bgr is None or bgr.size == 0:
        raise ValueError(f"image file {path} cannot be read as an image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


#: columns of the sampling map handed to cv2.remap (which needs fewer than SHRT_MAX of each)
_REMAP_COLS = 4096


def sample_rgb(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples ``(n, 3)`` float of an ``(H, W, 3)`` image at pixels ``uv (n, 2)``
    (column, row; the border pixel is repeated outside the image)."""
    uv = np.asarray(uv, np.float32).reshape(-1, 2)
    image = np.ascontiguousarray(image)
    # cv2.remap takes maps of fewer than SHRT_MAX rows and columns: a mesh's vertices (the demo's
    # hull has > 32767) are sampled as rows of a (rows, _REMAP_COLS) map, padded with the last pixel
    n = uv.shape[0]
    if n == 0:
        return np.zeros((0, 3))
    rows = -(-n // _REMAP_COLS)
    grid = np.concatenate([uv, np.repeat(uv[-1:], rows * _REMAP_COLS - n, axis=0)])
    grid = grid.reshape(rows, _REMAP_COLS, 2)
    out = cv2.remap(image, grid[..., 0], grid[..., 1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, 3)[:n].astype(float)


def median_per_point(point: np.ndarray, samples: np.ndarray, n_points: int) -> np.ndarray:
    """Per-channel median ``(n_points, 3)`` uint8 of ``samples (N, 3)`` grouped by
    ``point (N,)`` in ``0..n_points-1``; :data:`NO_COLOUR` for a point without samples."""
    out = np.tile(np.array(NO_COLOUR, np.uint8), (n_points, 1))
    order = np.argsort(point, kind="stable")
    starts = np.searchsorted(point[order], np.arange(n_points + 1))
    for i in range(n_points):
        rows = order[starts[i]:starts[i + 1]]
        if rows.size:
            out[i] = np.clip(np.rint(np.median(samples[rows], axis=0)), 0, 255).astype(np.uint8)
    return out


def point_colours(images, frame: np.ndarray, point: np.ndarray, uv: np.ndarray, n_points: int,
                  used: np.ndarray | None = None) -> np.ndarray:
    """The colour of every point: the median of its observations' image colours.

    Parameters
    ----------
    images : sequence of ``(H, W, 3)`` uint8 RGB images, indexed by ``frame``.
    frame : (N,) int, the image of each observation.
    point : (N,) int in ``0..n_points-1``, the point of each observation.
    uv : (N, 2) observed pixels.
    n_points : int.
    used : (N,) bool, the observations to use (default all; e.g. not rejected).

    Returns
    -------
    (n_points, 3) uint8 RGB.
    """
    frame, point = np.asarray(frame, np.int64), np.asarray(point, np.int64)
    uv = np.asarray(uv, float)
    if not (frame.shape == point.shape == uv.shape[:1] and uv.ndim == 2 and uv.shape[1] == 2):
        raise ValueError(f"frame (N,), point (N,) and uv (N, 2) must match, got {frame.shape}, "
                         f"{point.shape}, {uv.shape}")
    keep = np.ones(frame.shape, bool) if used is None else np.asarray(used, bool)
    if frame.size and (frame.min() < 0 or frame.max() >= len(images)):
        raise ValueError(f"observation frames must index the {len(images)} images, got "
                         f"{frame.min()}..{frame.max()}")
    samples = np.zeros((frame.size, 3))
    for j in np.unique(frame[keep]):
        rows = np.flatnonzero(keep & (frame == j))
        samples[rows] = sample_rgb(images[j], uv[rows])
    return median_per_point(point[keep], samples[keep], n_points)


def result_colours(result, images) -> np.ndarray:
    """:func:`point_colours` of an :class:`~reconstruct.scan.result.ScanResult`: ``images`` indexed by
    frame id (the k-th image is frame k), observations the 3-sigma pass kept."""
    model = result.model
    return point_colours(images, result.frame_ids[model.iframe], model.ipoint, model.uv,
                         model.n_points, ~result.rejected)
