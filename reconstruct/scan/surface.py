"""The object's surface from its silhouettes: segmentation, visual hull, vertex colours.

Cameras are the reconstruction's, calibrated or estimated (:class:`ViewCameras`): OpenCV's
projection of ``x = R_j p_in_obj + t_j`` with the model's ``K`` and distortion vector, pixels with
the origin at the centre of the top-left pixel (docs/conventions.md).

* **Silhouettes** (:func:`segment_object`): the turntable's plain background (a backdrop and the
  table) is told from the object by OpenCV's GrabCut, seeded by the reconstruction itself: the
  sparse points' projections are the object (sure inside at the points, probably inside their
  convex hull), everything beyond a margin around them is background. The colour models and the
  graph cut then place the outline between. ``--masks DIR`` replaces this with the user's masks.
* **Visual hull** (:func:`visual_hull`): the field ``phi(p) = min_j s_j(pi_j(p))`` over the views,
  ``s_j`` the signed distance in pixels to the silhouette's outline (positive inside), sampled on
  a voxel grid over the points' box and closed by scikit-image's marching cubes at ``phi = 0``.
  The zero level of ``phi`` is the visual hull itself (a point is inside every silhouette iff
  ``phi > 0``), and the signed distances let the cubes place the surface between voxels. A view
  where a voxel projects behind the camera, or outside the image while the silhouette touches the
  image's border (the object is cut off there), does not carve it. A coarse
  pass finds the hull's box; a fine pass meshes it.
* **Colour** (:func:`vertex_colours`): the median of the images' colours over the views facing a
  vertex (angle between its normal and the ray to the camera below 60 degrees, inside that view's
  silhouette), else the view facing it most.

scikit-image's ``measure.marching_cubes`` (Lewiner) was chosen over Open3D: the field is a plain
numpy volume, scikit-image is a small, well-kept pure-wheel dependency (numpy, scipy), while
Open3D is a 400 MB wheel whose TSDF and Poisson paths need depth maps or oriented dense points
this module does not have.

From one ring of views the hull bulges where no view sees past the object (above a sphere's pole
seen from an elevation ``e`` it reaches ``R / cos e``); bench/surface.py measures how far.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh
from scipy import ndimage
from skimage import measure

from reconstruct.geometry.cameras import full_from_opencv, project_opencv

#: GrabCut margin around the points' projected box, as a fraction of the box's larger side.
SEED_MARGIN = 0.35
#: GrabCut iterations (OpenCV's samples use 5).
GRABCUT_ITERATIONS = 5
#: a vertex takes its colour from views whose ray makes less than this angle with its normal.
FACING_DEG = 60.0


@dataclass(frozen=True)
class ViewCameras:
    """The camera of every view: ``K (3, 3)``, OpenCV's distortion vector ``dist`` (4, 5 or 8),
    ``R (n, 3, 3)``, ``t (n, 3)`` with ``p_in_cam = R[j] p_in_obj + t[j]``, ``image_size (W, H)``."""

    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image_size: tuple

    @classmethod
    def of_result(cls, result) -> "ViewCameras":
        """The cameras of an :class:`~reconstruct.scan.result.ScanResult`'s model frames."""
        R, t = result.cam_from_object()
        model = result.model
        return cls(model.K(result.params), np.asarray(model.dist_coeffs(result.params), float), R, t,
                   tuple(result.camera.image_size))

    @property
    def n_views(self) -> int:
        return len(self.R)

    def in_camera(self, p_in_obj: np.ndarray, j: int) -> np.ndarray:
        """``(m, 3)`` camera-frame coordinates of object points ``(m, 3)`` in view ``j``."""
        return p_in_obj @ self.R[j].T + self.t[j]

    def project(self, p_in_obj: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray]:
        """``(uv (m, 2) pixels, in_front (m,) bool)`` of object points in view ``j`` (OpenCV's
        projection, :func:`reconstruct.geometry.cameras.project_opencv`)."""
        x = self.in_camera(p_in_obj, j)
        in_front = x[:, 2] > 0
        x = np.where(in_front[:, None], x, np.array([0.0, 0.0, 1.0]))   # behind: not projected
        return project_opencv(x, full_from_opencv(self.K, self.dist)), in_front

    def centres_in_obj(self) -> np.ndarray:
        """``(n, 3)`` camera centres in the object frame."""
        return -np.einsum("jba,jb->ja", self.R, self.t)


# -- silhouettes ---------------------------------------------------------------------------------------

def largest_component_filled(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of ``mask`` with its holes filled (bool, same shape)."""
    labels, n = ndimage.label(mask, structure=np.ones((3, 3)))
    if n == 0:
        return np.zeros_like(mask, bool)
    sizes = np.bincount(labels.ravel())[1:]
    return ndimage.binary_fill_holes(labels == 1 + int(np.argmax(sizes)))


def temporal_range(images) -> np.ndarray:
    """``(H, W)`` uint8, the range (max - min) of each pixel's grey level over the images: the
    turntable's background stands still, the object's surface turns (a feature passing a pixel
    changes it)."""
    grey = [cv2.cvtColor(np.ascontiguousarray(im), cv2.COLOR_RGB2GRAY) if im.ndim == 3 else im
            for im in images]
    lo, hi = grey[0].copy(), grey[0].copy()
    for g in grey[1:]:
        np.minimum(lo, g, out=lo)
        np.maximum(hi, g, out=hi)
    return hi - lo


def grabcut_input(image_rgb: np.ndarray, motion: np.ndarray | None) -> np.ndarray:
    """The 3 channels GrabCut models: the colours; for a grey image (equal channels) with a
    ``motion`` image (:func:`temporal_range`), the grey level and twice the motion instead of
    three copies of the grey, so the still background is a cue as well as its brightness."""
    rgb = np.ascontiguousarray(image_rgb)
    if motion is None or not (np.array_equal(rgb[..., 0], rgb[..., 1])
                              and np.array_equal(rgb[..., 1], rgb[..., 2])):
        return rgb
    return np.ascontiguousarray(np.dstack([rgb[..., 0], motion, motion]))


def segment_object(image_rgb: np.ndarray, seeds_uv: np.ndarray,
                   motion: np.ndarray | None = None) -> np.ndarray:
    """The object's silhouette in one image, against the turntable's plain background.

    Parameters
    ----------
    image_rgb : (H, W, 3) uint8.
    seeds_uv : (m, 2) pixels known to lie on the object (the sparse points' projections seen in
        this view), at least 3.
    motion : (H, W) uint8 :func:`temporal_range` of the sequence, optional (used for grey images,
        :func:`grabcut_input`).

    Returns
    -------
    (H, W) bool, the largest object region with its holes filled.
    """
    H, W = image_rgb.shape[:2]
    seeds = np.asarray(seeds_uv, float)
    seeds = seeds[np.all(np.isfinite(seeds), axis=1) & (seeds[:, 0] >= 0) & (seeds[:, 0] <= W - 1)
                  & (seeds[:, 1] >= 0) & (seeds[:, 1] <= H - 1)]
    if len(seeds) < 3:
        raise ValueError(f"segmentation needs at least 3 object points in the image, got {len(seeds)}")
    lo, hi = seeds.min(0), seeds.max(0)
    pad = SEED_MARGIN * float(np.max(hi - lo))
    c0, r0 = np.maximum(np.floor(lo - pad), 0).astype(int)
    c1, r1 = np.minimum(np.ceil(hi + pad), [W - 1, H - 1]).astype(int)
    # GrabCut runs on the box and a band of background around it (its colour model's samples)
    band = int(np.ceil(pad / 2))
    C0, R0 = max(c0 - band, 0), max(r0 - band, 0)
    C1, R1 = min(c1 + band, W - 1), min(r1 + band, H - 1)
    mask = np.full((R1 - R0 + 1, C1 - C0 + 1), cv2.GC_BGD, np.uint8)
    mask[r0 - R0:r1 - R0 + 1, c0 - C0:c1 - C0 + 1] = cv2.GC_PR_BGD
    local = np.round(seeds - (C0, R0)).astype(np.int32)
    cv2.fillConvexPoly(mask, cv2.convexHull(local), cv2.GC_PR_FGD)
    mask[local[:, 1], local[:, 0]] = cv2.GC_FGD
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    cv2.grabCut(grabcut_input(image_rgb, motion)[R0:R1 + 1, C0:C1 + 1], mask, None, bgd, fgd,
                GRABCUT_ITERATIONS, cv2.GC_INIT_WITH_MASK)
    out = np.zeros((H, W), bool)
    out[R0:R1 + 1, C0:C1 + 1] = (mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)
    return largest_component_filled(out)


def result_seeds(result) -> list[np.ndarray]:
    """Per model frame, ``(m, 2)`` the observed pixels of the points the 3-sigma pass kept."""
    model = result.model
    keep = ~result.rejected
    return [model.uv[keep & (model.iframe == j)] for j in range(model.n_frames)]


# -- visual hull ---------------------------------------------------------------------------------------

def signed_distance_px(mask: np.ndarray) -> np.ndarray:
    """``(H, W)`` float32 signed distance in pixels to the outline of ``mask`` (positive inside;
    the outline runs along the pixel edges, so a pixel next to it is at +-0.5)."""
    m = mask.astype(np.uint8)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.where(mask, inside - 0.5, 0.5 - outside).astype(np.float32)


def touches_border(mask: np.ndarray) -> bool:
    """True when the silhouette reaches the image's border (the object may go on beyond it)."""
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def hull_field(points: np.ndarray, masks, cameras: ViewCameras, clamp_px: float) -> np.ndarray:
    """``phi (m,)`` = the minimum over views of the silhouettes' signed distance at the points'
    projections, in pixels, clamped below at ``-clamp_px`` (only values near 0 shape the surface).
    A view whose silhouette lies inside the image carves what projects outside it; one whose
    silhouette touches the border (the object is cut off) leaves that alone, as it does points
    behind the camera; a point no view sees gets ``-clamp_px``."""
    W, H = cameras.image_size
    phi = np.full(len(points), np.inf)
    active = np.arange(len(points))
    for j, mask in enumerate(masks):
        if mask is None or active.size == 0:
            continue
        sd = signed_distance_px(mask)
        uv, front = cameras.project(points[active], j)
        inside = front & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
        s = ndimage.map_coordinates(sd, (uv[inside, 1], uv[inside, 0]), order=1, mode="nearest")
        idx = active[inside]
        phi[idx] = np.minimum(phi[idx], s)
        if not touches_border(mask):     # the whole object is in view: outside the image is empty
            gone = active[front & ~inside]
            phi[gone] = -clamp_px
        active = active[phi[active] > -clamp_px]
    return np.clip(np.where(np.isinf(phi), -clamp_px, phi), -clamp_px, None)


def _grid(lo: np.ndarray, hi: np.ndarray, n_max: int):
    step = float(np.max(hi - lo)) / (n_max - 1)
    shape = np.maximum(np.ceil((hi - lo) / step).astype(int) + 1, 2)
    axes = [lo[a] + step * np.arange(shape[a]) for a in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return pts, tuple(shape), step


def pixels_per_unit(cameras: ViewCameras, centre: np.ndarray) -> float:
    """Median over the views of the image scale at ``centre`` (pixels per object unit)."""
    z = np.array([cameras.in_camera(centre[None], j)[0, 2] for j in range(cameras.n_views)])
    return float(cameras.K[0, 0] / np.median(z[z > 0]))


@dataclass(frozen=True)
class Surface:
    """A closed triangle mesh in the object frame: ``vertices (n, 3)``, ``faces (m, 3)``, with
    ``method`` (how it was made) and ``voxel`` (the grid step, object units)."""

    vertices: np.ndarray
    faces: np.ndarray
    method: str
    voxel: float

    def mesh(self, colours=None) -> trimesh.Trimesh:
        return trimesh.Trimesh(self.vertices, self.faces, vertex_colors=colours, process=False)

    def summary(self, watertight: bool) -> dict:
        """``scan.json``'s ``surface``: method, vertices, faces, watertight, voxel."""
        return {"method": self.method, "vertices": int(len(self.vertices)),
                "faces": int(len(self.faces)), "watertight": bool(watertight),
                "voxel": float(self.voxel)}


def visual_hull(masks, cameras: ViewCameras, points: np.ndarray, n_voxels: int = 160,
                coarse_voxels: int = 48) -> Surface:
    """The visual hull of the silhouettes as a closed mesh.

    Parameters
    ----------
    masks : per view (H, W) bool silhouettes, or None for a view without one.
    cameras : the views' cameras.
    points : (n, 3) the sparse points (object frame): the search box is their box, grown by
        their extent on every side (the hull of one ring of views reaches past the points).
    n_voxels : grid points along the longest side of the hull's box (the fine pass).
    coarse_voxels : the same for the coarse pass over the search box.

    Returns
    -------
    Surface (method ``"visual_hull"``), the largest closed component.

    Raises
    ------
    ValueError
        No voxel lies inside every silhouette.
    """
    points = np.asarray(points, float)
    lo, hi = points.min(0), points.max(0)
    ext = float(np.max(hi - lo))
    lo, hi = lo - ext, hi + ext
    px = pixels_per_unit(cameras, 0.5 * (lo + hi))
    grid, shape, step = _grid(lo, hi, coarse_voxels)
    inside = hull_field(grid, masks, cameras, clamp_px=2 * step * px) > 0
    if not inside.any():
        raise ValueError("no voxel lies inside every silhouette: the masks and the cameras disagree")
    occupied = grid[inside]
    lo, hi = occupied.min(0) - 2 * step, occupied.max(0) + 2 * step
    grid, shape, step = _grid(lo, hi, n_voxels)
    phi = hull_field(grid, masks, cameras, clamp_px=3 * step * px).reshape(shape)
    phi = np.pad(phi, 1, constant_values=-3 * step * px)            # closed at the box's faces
    verts, faces, _, _ = measure.marching_cubes(phi, level=0.0, spacing=(step, step, step))
    verts = verts + (lo - step)
    mesh = trimesh.Trimesh(verts, faces[:, ::-1], process=True)   # outward normals (phi > 0 inside)
    parts = mesh.split(only_watertight=False)
    mesh = max(parts, key=lambda m: len(m.faces)) if len(parts) else mesh
    return Surface(np.asarray(mesh.vertices), np.asarray(mesh.faces), "visual_hull", step)


# -- colours -------------------------------------------------------------------------------------------

def vertex_colours(surface: Surface, images, cameras: ViewCameras, masks=None) -> np.ndarray:
    """``(n, 3)`` uint8 RGB per vertex: the per-channel median over the views facing it
    (:data:`FACING_DEG`) whose silhouette holds it, or where none does the one view facing it most
    (the underside of an object on a turntable faces no camera: grey 128)."""
    from reconstruct.features.colour import NO_COLOUR, sample_rgb

    mesh = surface.mesh()
    v, n = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
    centres = cameras.centres_in_obj()
    W, H = cameras.image_size
    samples = np.full((cameras.n_views, len(v), 3), np.nan)
    cosine = np.full((cameras.n_views, len(v)), -np.inf)
    for j, image in enumerate(images):
        ray = centres[j] - v
        cos = np.sum(ray * n, axis=1) / np.linalg.norm(ray, axis=1)
        uv, front = cameras.project(v, j)
        ok = (cos > 0) & front & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
        if masks is not None and masks[j] is not None:
            ok[ok] = masks[j][np.round(uv[ok, 1]).astype(int), np.round(uv[ok, 0]).astype(int)]
        samples[j, ok] = sample_rgb(image, uv[ok])
        cosine[j, ok] = cos[ok]
    facing = cosine > np.cos(np.radians(FACING_DEG))
    best = np.argmax(cosine, axis=0)
    facing[best, np.arange(len(v))] |= ~facing.any(axis=0) & np.isfinite(cosine.max(axis=0))
    samples[~facing] = np.nan
    seen = facing.any(axis=0)
    out = np.tile(np.array(NO_COLOUR, np.uint8), (len(v), 1))
    out[seen] = np.clip(np.rint(np.nanmedian(samples[:, seen], axis=0)), 0, 255).astype(np.uint8)
    return out
