"""Simulate a sequence: ground truth, rendered frames and synthetic tracks for one scene.

Three scenes share one flow: check the rig, project the structure (``cv2.projectPoints``), decide
per frame which points are seen, render the frames (unless tracks only), then draw the tracks.
Randomness comes from a :class:`Randomness` of independent streams, so turning rendering on or off
never changes the tracks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .conic import distort_pixels, ellipse_centres_px, plane_homography
from .render import (RenderOptions, SampleRays, StaticScene, bbox_slices, grid_block_adaptive,
                     grid_content, object_content, render_frame, segment_content, union_slices)
from .rig import Rig, quat_from_matrix
from .scenes import GridSpec, Shape
from .tracks import TrackOptions, make_segment_tracks, make_tracks, still_tracks


class RigError(ValueError):
    """A rig that cannot produce the requested images (camera inside the object, target out of
    view)."""


@dataclass
class Randomness:
    """Independent random streams derived from one seed."""

    seed: int

    def __post_init__(self):
        names = ("rig", "scene", "frames", "image", "tracks", "background")
        seqs = np.random.SeedSequence(int(self.seed)).spawn(len(names))
        for name, sq in zip(names, seqs):
            setattr(self, name, np.random.default_rng(sq))


@dataclass
class FrameEvents:
    """Missing frames (no image, no observations) and per-frame occluding rectangles
    ``(u0, v0, u1, v1)`` in pixels (None = no occluder)."""

    missing: tuple = ()
    occluders: list = field(default_factory=list)


@dataclass
class Simulation:
    """Everything one run produces.

    Attributes
    ----------
    truth : dict, the content of ``truth.json`` (documented in docs/turntable-sim.md).
    images : list of (H, W) uint8 arrays, None for missing frames or when not rendered.
    tracks : (N, 4) float array ``frame, track, u, v`` or None (lines scene).
    segments : (M, 6) float array ``frame, segment, u1, v1, u2, v2`` or None.
    outlier : (N,) or (M,) bool, which rows of the tracks (or segments) are gross outliers.
    """

    truth: dict
    images: list
    tracks: np.ndarray | None
    segments: np.ndarray | None
    outlier: np.ndarray


def along_polyline(vertices: np.ndarray, closed: bool, per_edge: int = 16) -> np.ndarray:
    """Points ``(k, 3)`` along the edges of a polyline (vertices ``(m, 3)``), ``per_edge`` per
    edge, so that their projections bound the edges' images also under distortion."""
    v = np.asarray(vertices, float)
    ends = np.roll(v, -1, axis=0) if closed else v[1:]
    starts = v if closed else v[:-1]
    s = np.linspace(0.0, 1.0, per_edge + 1)[:, None, None]
    return (starts[None] + s * (ends - starts)[None]).reshape(-1, 3)


def _in_image(uv: np.ndarray, image_size) -> np.ndarray:
    W, H = image_size
    return (uv[..., 0] >= -0.5) & (uv[..., 0] <= W - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] <= H - 0.5)


def _box_hits_rect(box_uv: np.ndarray, rect) -> bool:
    if rect is None:
        return False
    u0, v0, u1, v1 = rect
    return not (box_uv[:, 0].max() < u0 or box_uv[:, 0].min() > u1
                or box_uv[:, 1].max() < v0 or box_uv[:, 1].min() > v1)


def random_occluders(rig: Rig, boxes_uv: list, probability: float, rng: np.random.Generator) -> list:
    """Per frame, with ``probability``, a rectangle covering 20-50 % of each side of the frame's
    target box ``boxes_uv[j]`` ``(n, 2)`` at a random place over it; else None."""
    if not 0 <= probability <= 1:
        raise ValueError(f"occlusion probability must lie in [0, 1], got {probability}")
    out = []
    for box in boxes_uv:
        lo, hi = box.min(axis=0), box.max(axis=0)
        size = rng.uniform(0.2, 0.5, 2) * (hi - lo)
        corner = lo + rng.uniform(0, 1, 2) * (hi - lo - size)
        take = rng.uniform() < probability
        out.append((float(corner[0]), float(corner[1]), float(corner[0] + size[0]),
                    float(corner[1] + size[1])) if take else None)
    return out


def check_points_in_view(rig: Rig, points: np.ndarray, what: str) -> None:
    """Raise :class:`RigError` if a point ``(n, 3)`` is behind the camera or outside the image in
    some frame."""
    W, H = rig.image_size
    for j in range(rig.n_frames):
        z = rig.points_in_cam(points, j)[:, 2]
        if np.any(z <= 0):
            i = int(np.argmax(z <= 0))
            raise RigError(f"target out of view: {what} point {i} is behind the camera in frame {j}")
        uv = rig.project(points, j)
        bad = ~_in_image(uv, rig.image_size)
        if np.any(bad):
            i = int(np.argmax(bad))
            raise RigError(f"target out of view: {what} point {i} projects to ({uv[i, 0]:.1f}, "
                           f"{uv[i, 1]:.1f}) in frame {j}, outside the {W}x{H} image")


def rig_truth(rig: Rig) -> dict:
    """The rig part of ``truth.json``."""
    return {"K": rig.K.tolist(), "image_size": list(rig.image_size), "dist": rig.dist.tolist(),
            "R_cam_table": rig.R_cam_table.tolist(), "q_cam_table": quat_from_matrix(rig.R_cam_table).tolist(),
            "t": rig.t_cam_table.tolist(), "c": rig.c.tolist(), "tilt_deg": rig.tilt_deg,
            "distance": rig.distance, "angles_deg": rig.angles_deg.tolist(), "motion": rig.motion,
            "t_frames": rig.t_frames.tolist()}


def _uv_lists(uv: np.ndarray, seen: np.ndarray) -> list:
    """Per frame, per point ``[u, v]`` or None: from ``(F, n, 2)`` and ``(F, n)`` bool."""
    return [[[float(a), float(b)] if s and np.isfinite(a) else None for (a, b), s in zip(fr, sf)]
            for fr, sf in zip(uv, seen)]


def _progress(iterable, total, enabled, desc):
    if not enabled:
        return iterable
    from tqdm import tqdm
    # disable=None: a bar on a terminal only, never into a log
    return tqdm(iterable, total=total, desc=desc, unit="frame", leave=False, disable=None)


def _finish_truth(truth, rig, events, images_rendered, track_opts, outlier_rows):
    truth["missing_frames"] = [int(j) for j in events.missing]
    truth["occluders_px"] = [None if r is None else list(r) for r in events.occluders]
    truth["images"] = [None if (j in events.missing or not images_rendered) else f"frame_{j:03d}.png"
                       for j in range(rig.n_frames)]
    truth["track_options"] = track_opts.to_dict()
    truth["outliers"] = outlier_rows
    return truth


# -- dot grid ---------------------------------------------------------------------------------------

def check_grid_rig(rig: Rig, grid: GridSpec) -> None:
    """Raise :class:`RigError` unless every frame sees the dotted side of the grid with every dot
    wholly inside the image."""
    for j in range(rig.n_frames):
        if rig.camera_centre_in_obj(j)[2] <= 0:
            raise RigError(f"target out of view: the camera is on or below the grid plane in frame {j} "
                           f"(tilt {rig.tilt_deg:.1f} deg; above the table needs tilt > 90)")
    check_points_in_view(rig, dot_outlines(grid), "grid dot outline")


def dot_outlines(grid: GridSpec, n_per_dot: int = 24) -> np.ndarray:
    """``(rows * cols * n_per_dot, 3)`` points on every dot's rim (dot-major)."""
    phi = np.linspace(0, 2 * np.pi, n_per_dot, endpoint=False)
    rim = grid.radius * np.column_stack([np.cos(phi), np.sin(phi), 0 * phi])
    return (grid.points()[:, None, :] + rim[None, :, :]).reshape(-1, 3)


def grid_projections(rig: Rig, grid: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """Projected dot centres and ellipse centroids, each ``(n_frames, n_dots, 2)`` pixels.

    The centroid is the centre of the conic ``H^-T C H^-1`` (exact without distortion); with
    distortion it is that centre passed through the distortion (first-order)."""
    pts = grid.points()
    centres = np.array([rig.project(pts, j) for j in range(rig.n_frames)])
    cents = []
    for j in range(rig.n_frames):
        H = plane_homography(rig.K, *rig.pose_cam_obj(j))
        cents.append(distort_pixels(ellipse_centres_px(H, pts[:, :2], grid.radius), rig.K, rig.dist))
    return centres, np.array(cents)


def simulate_grid(rig: Rig, grid: GridSpec, render: RenderOptions | None, track_opts: TrackOptions,
                  rand: Randomness, missing=(), occlusion: float = 0.0, progress: bool = False) -> Simulation:
    """Dot-grid target lying on the turntable.

    Parameters
    ----------
    rig : the camera and motion; ``rig.c`` places the grid relative to the axis.
    grid : the target.
    render : how to render, or None for tracks and truth only.
    track_opts : synthetic track noise, dropouts, outliers (visibility is always "all" dots that
        are wholly inside the image and not occluded).
    rand : random streams.
    missing : frame indices without an image.
    occlusion : probability that a frame has an occluding rectangle over the target.
    """
    check_grid_rig(rig, grid)
    pts = grid.points()
    n = len(pts)
    F = rig.n_frames
    centres, centroids = grid_projections(rig, grid)
    rims = dot_outlines(grid).reshape(n, -1, 3)
    hx, hy = grid.half_extent
    corners = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], float)
    sheet = along_polyline(corners, closed=True)   # edges curve under distortion
    sheet_uv = [rig.project(sheet, j) for j in range(F)]
    events = FrameEvents(tuple(sorted(set(int(m) for m in missing))),
                         random_occluders(rig, sheet_uv, occlusion, rand.frames))
    seen = np.zeros((F, n), bool)
    for j in range(F):
        if j in events.missing:
            continue
        for i in range(n):
            seen[j, i] = not _box_hits_rect(rig.project(rims[i], j), events.occluders[j])
    images = [None] * F
    if render is not None:
        table_z = -rig.c[2]
        disk_r = render.disk_radius or 1.3 * float(np.hypot(hx, hy)) + float(np.hypot(*rig.c[:2]))
        rays = SampleRays(rig, render.supersample)
        static = StaticScene(rig, rays, table_z, disk_r, render)
        # On a turntable the sheet lies on the disk, the case grid_block_adaptive handles.
        on_table = rig.motion == "turntable"
        for j in _progress(range(F), F, progress, "grid"):
            if j in events.missing:
                continue
            region = union_slices(bbox_slices(sheet_uv[j], rig.image_size),
                                  _rect_slices(events.occluders[j], rig.image_size))

            def content(x, y, vals, depth, rows, cols):
                return grid_content(rig, j, grid, x, y, vals, depth, render)

            def pixel_content(rows, cols):
                return grid_block_adaptive(rig, j, grid, rays, static, rows, cols,
                                           events.occluders[j], render)
            images[j] = render_frame(rig, rays, static, region, content, events.occluders[j],
                                     render, rand.image,
                                     pixel_content if on_table else None)
    tracks, outlier = make_tracks(centres, seen, track_opts, rig.image_size, rand.tracks)
    truth = {"scene": "grid", **rig_truth(rig), "grid": grid.to_dict(), "units": grid.units,
             "points": pts.tolist(), "centres_px": _uv_lists(centres, seen),
             "centroids_px": _uv_lists(centroids, seen),
             "render": None if render is None else render.to_dict()}
    _finish_truth(truth, rig, events, render is not None, track_opts, tracks[outlier][:, :2].astype(int).tolist())
    return Simulation(truth, images, tracks, None, outlier)


def _rect_slices(rect, image_size):
    if rect is None:
        return None
    return bbox_slices(np.array([[rect[0], rect[1]], [rect[2], rect[3]]]), image_size, pad_px=1.0)


# -- textured solid ----------------------------------------------------------------------------------

def check_object_rig(rig: Rig, shape: Shape, points: np.ndarray) -> None:
    """Raise :class:`RigError` if the camera is inside the solid's bounding sphere or a point
    leaves the image in some frame."""
    for j in range(rig.n_frames):
        d = np.linalg.norm(rig.camera_centre_in_obj(j))
        if d <= shape.bounding_radius:
            raise RigError(f"camera inside the object: in frame {j} the camera is {d:.3g} from the "
                           f"{shape.kind}'s centre, within its bounding radius {shape.bounding_radius:.3g}")
    check_points_in_view(rig, points, shape.kind)


def object_visibility(rig: Rig, shape: Shape, points: np.ndarray, rule: str) -> np.ndarray:
    """``(n_frames, n)`` bool: "normal" = the outward surface normal faces the camera (exact
    self-occlusion for a convex solid), "all" = every point."""
    if rule == "all":
        return np.ones((rig.n_frames, len(points)), bool)
    normals = shape.normals(points)
    return np.array([np.sum(normals * (rig.camera_centre_in_obj(j) - points), axis=1) > 0
                     for j in range(rig.n_frames)])


def simulate_object(rig: Rig, shape: Shape, points: np.ndarray, blob_radius: float,
                    render: RenderOptions | None, track_opts: TrackOptions, rand: Randomness,
                    missing=(), occlusion: float = 0.0, progress: bool = False) -> Simulation:
    """A convex solid (sphere, cube, can) with dark blobs of ``blob_radius`` around ``points``.

    Tracks follow ``track_opts.visibility``; ``centroids_px`` are the centroids of the rendered
    blob regions (supersample coverage, before blur), recorded where the point is seen and its
    blob lies wholly inside the image and clear of the occluder; None when not rendered."""
    points = np.asarray(points, float)
    check_object_rig(rig, shape, points)
    n, F = len(points), rig.n_frames
    centres = np.array([rig.project(points, j) for j in range(F)])
    outlines_uv = [rig.project(shape.outline_points(), j) for j in range(F)]
    events = FrameEvents(tuple(sorted(set(int(m) for m in missing))),
                         random_occluders(rig, outlines_uv, occlusion, rand.frames))
    seen = object_visibility(rig, shape, points, track_opts.visibility)
    for j in range(F):
        if j in events.missing:
            seen[j] = False
        elif events.occluders[j] is not None:
            u0, v0, u1, v1 = events.occluders[j]
            c = centres[j]
            seen[j] &= ~((c[:, 0] >= u0) & (c[:, 0] <= u1) & (c[:, 1] >= v0) & (c[:, 1] <= v1))
    centroids = np.full((F, n, 2), np.nan)
    images = [None] * F
    if render is not None:
        table_z = shape.bottom_z - rig.c[2]
        disk_r = render.disk_radius or 1.6 * shape.bounding_radius + float(np.hypot(*rig.c[:2]))
        rays = SampleRays(rig, render.supersample)
        static = StaticScene(rig, rays, table_z, disk_r, render)
        normal_seen = object_visibility(rig, shape, points, "normal")
        corners = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], float)
        for j in _progress(range(F), F, progress, shape.kind):
            if j in events.missing:
                continue
            region = union_slices(bbox_slices(outlines_uv[j], rig.image_size, pad_px=3.0),
                                  _rect_slices(events.occluders[j], rig.image_size))
            found = []

            def content(x, y, vals, depth, rows, cols):
                vals, stats = object_content(rig, j, shape, points, blob_radius, rays, rows, cols,
                                             vals, depth, render)
                found.append(stats)
                return vals
            images[j] = render_frame(rig, rays, static, region, content, events.occluders[j],
                                     render, rand.image)
            cj = found[0].centroids()
            for i in range(n):
                box = rig.project(points[i] + blob_radius * corners, j)
                if (normal_seen[j, i] and found[0].count[i] > 0
                        and np.all(_in_image(box, rig.image_size))
                        and not _box_hits_rect(box, events.occluders[j])):
                    centroids[j, i] = cj[i]
    tracks, outlier = make_tracks(centres, seen, track_opts, rig.image_size, rand.tracks)
    truth = {"scene": "object", **rig_truth(rig), "grid": None, "shape": shape.to_dict(),
             "blob_radius": float(blob_radius), "units": "scene units", "points": points.tolist(),
             "normals": shape.normals(points).tolist(),
             "centres_px": _uv_lists(centres, seen),
             "centroids_px": _uv_lists(centroids, seen & np.isfinite(centroids[..., 0])),
             "render": None if render is None else render.to_dict()}
    _finish_truth(truth, rig, events, render is not None, track_opts, tracks[outlier][:, :2].astype(int).tolist())
    return Simulation(truth, images, tracks, None, outlier)


def add_background(sim: Simulation, count: int, rand: Randomness) -> Simulation:
    """Add ``count`` still background tracks (:func:`~turntable_sim.tracks.still_tracks`) to an
    object scene's tracks, with ids after the object's points; ``truth["background_tracks"]`` lists
    their ids and ``truth["background_px"]`` their true positions. They are not drawn in the
    images (tracks only)."""
    t = sim.truth
    n = len(t["points"])
    rows, pos = still_tracks(len(t["angles_deg"]), count, n, TrackOptions(**t["track_options"]),
                             t["image_size"], t["missing_frames"], rand.background)
    tracks = np.vstack([sim.tracks, rows])
    order = np.lexsort((tracks[:, 1], tracks[:, 0]))
    outlier = np.concatenate([sim.outlier, np.zeros(len(rows), bool)])[order]
    t["background_tracks"] = list(range(n, n + count))
    t["background_px"] = pos.tolist()
    return Simulation(t, sim.images, tracks[order], None, outlier)


# -- line segments -----------------------------------------------------------------------------------

def simulate_lines(rig: Rig, segments: np.ndarray, render: RenderOptions | None,
                   track_opts: TrackOptions, rand: Randomness, missing=(), occlusion: float = 0.0,
                   progress: bool = False, kind: str = "segments") -> Simulation:
    """Line segments ``(m, 2, 3)`` (object frame) seen as a wire frame (no self-occlusion).

    ``points`` in the truth are the endpoints ``(2m, 3)``, segment ``s`` joining points ``2s`` and
    ``2s + 1``. A segment is observed in a frame unless the frame is missing or an endpoint is under
    the occluder."""
    segments = np.asarray(segments, float)
    if segments.ndim != 3 or segments.shape[1:] != (2, 3) or len(segments) < 1:
        raise ValueError(f"segments must have shape (m, 2, 3) with m >= 1, got {segments.shape}")
    pts = segments.reshape(-1, 3)
    m, F = len(segments), rig.n_frames
    radius = float(np.max(np.linalg.norm(pts, axis=1)))
    for j in range(F):
        d = np.linalg.norm(rig.camera_centre_in_obj(j))
        if d <= radius:
            raise RigError(f"camera inside the object: in frame {j} the camera is {d:.3g} from the "
                           f"origin, within the segments' radius {radius:.3g}")
    check_points_in_view(rig, pts, "segment end")
    centres = np.array([rig.project(pts, j) for j in range(F)])
    events = FrameEvents(tuple(sorted(set(int(k) for k in missing))),
                         random_occluders(rig, list(centres), occlusion, rand.frames))
    seen_pts = np.ones((F, 2 * m), bool)
    for j in range(F):
        if j in events.missing:
            seen_pts[j] = False
        elif events.occluders[j] is not None:
            u0, v0, u1, v1 = events.occluders[j]
            c = centres[j]
            seen_pts[j] = ~((c[:, 0] >= u0) & (c[:, 0] <= u1) & (c[:, 1] >= v0) & (c[:, 1] <= v1))
    seen_seg = seen_pts[:, 0::2] & seen_pts[:, 1::2]
    seen_pts = np.repeat(seen_seg, 2, axis=1)
    images = [None] * F
    if render is not None:
        table_z = float(pts[:, 2].min()) - rig.c[2]
        disk_r = render.disk_radius or 1.6 * radius + float(np.hypot(*rig.c[:2]))
        rays = SampleRays(rig, render.supersample)
        static = StaticScene(rig, rays, table_z, disk_r, render)
        wire_points = np.vstack([along_polyline(seg, closed=False) for seg in segments])
        for j in _progress(range(F), F, progress, "lines"):
            if j in events.missing:
                continue
            region = union_slices(bbox_slices(rig.project(wire_points, j), rig.image_size,
                                              pad_px=render.line_width_px + 2),
                                  _rect_slices(events.occluders[j], rig.image_size))

            def content(x, y, vals, depth, rows, cols):
                return segment_content(rig, j, segments, x, y, vals, render)
            images[j] = render_frame(rig, rays, static, region, content, events.occluders[j],
                                     render, rand.image)
    seg_rows, outlier = make_segment_tracks(centres.reshape(F, m, 4), seen_seg, track_opts,
                                            rig.image_size, rand.tracks)
    truth = {"scene": "lines", "lines_kind": kind, **rig_truth(rig), "grid": None,
             "units": "scene units", "points": pts.tolist(),
             "segments": [[2 * s, 2 * s + 1] for s in range(m)],
             "centres_px": _uv_lists(centres, seen_pts),
             "centroids_px": [[None] * (2 * m) for _ in range(F)],
             "render": None if render is None else render.to_dict()}
    _finish_truth(truth, rig, events, render is not None, track_opts, seg_rows[outlier][:, :2].astype(int).tolist())
    return Simulation(truth, images, None, seg_rows, outlier)

