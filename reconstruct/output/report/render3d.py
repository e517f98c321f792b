"""Offscreen 3D renders of a reconstruction with PyVista: points (in their colours), the surface,
segments, the turntable disk, the rotation axis and the camera centres, in side and top views (the
paper's figures 15-16 a, b), with axes titled in the length unit.

Everything is drawn in the object frame (docs/conventions.md), where the rotation axis is the line
through ``c`` along ``z``; the disk is drawn at the height the caller gives (:func:`table_height`).
"""

from __future__ import annotations

import os

import numpy as np

POINT_COLOUR = "royalblue"
TRUTH_COLOUR = "gray"
SEGMENT_COLOUR = "darkorange"
DISK_COLOUR = "tan"
CAMERA_COLOUR = "red"


def _pyvista():
    """Import PyVista for offscreen use only."""
    if not os.environ.get("DISPLAY"):
        # Without an X server VTK would first try X, warn, then fall back to EGL; ask for EGL directly.
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista

    pyvista.OFF_SCREEN = True
    return pyvista


def table_height(c_in_obj: np.ndarray, geometry_in_obj: np.ndarray, calibrated: bool) -> float | None:
    """The height of the turntable's top in the object frame, or None to leave the disk out.

    With a calibration the table plane is the table frame's ``z = 0``, i.e. ``z = c_z``; the object
    rests on the table, so where geometry reaches below it (the calibration's table frame is not
    the table's top, as in turntable-sim's truth whose origin is the object's centre) the disk goes
    under the lowest point. Without a calibration the plane's height is unknown: no disk.
    """
    if not calibrated:
        return None
    low = float(np.min(geometry_in_obj[:, 2])) if len(geometry_in_obj) else float(c_in_obj[2])
    return min(float(c_in_obj[2]), low)


def disk_radius(points_in_obj: np.ndarray, axis_xy: np.ndarray) -> float:
    """Radius of the drawn turntable: 1.15 times the largest distance of any point from the axis
    (1 when there are no points)."""
    if len(points_in_obj) == 0:
        return 1.0
    r = float(np.max(np.linalg.norm(points_in_obj[:, :2] - axis_xy, axis=1)))
    return 1.15 * r if r > 0 else 1.0


#: thickness of the drawn turntable slab, as a fraction of its radius (visible edge-on in side views).
DISK_THICKNESS = 0.03
#: screen axes (horizontal, vertical) and camera direction, view up of each orthographic view.
VIEWS = {"side": ((0, 2), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),   # looking along +y, z up
         "top": ((0, 1), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0))}     # looking down -z, y up


def _frame_view(plotter, geometry: np.ndarray, view: str, aspect: float) -> None:
    """Point an orthographic camera of ``VIEWS[view]`` at the bounding box of ``geometry`` (n, 3)."""
    (h, v), towards_camera, up = VIEWS[view]
    lo, hi = geometry.min(0), geometry.max(0)
    centre = 0.5 * (lo + hi)
    extent = float(np.max(hi - lo)) or 1.0
    plotter.camera_position = [tuple(centre + 4 * extent * np.array(towards_camera)), tuple(centre),
                               up]
    # parallel_scale is half the viewport height in world units; a 44 % margin holds the axes' labels
    plotter.camera.parallel_scale = 0.72 * max(hi[v] - lo[v], (hi[h] - lo[h]) / aspect, 1e-9)


def render_views(paths: dict, points_in_obj: np.ndarray, c_in_obj: np.ndarray,
                 segments_in_obj: np.ndarray | None = None,
                 truth_in_obj: np.ndarray | None = None,
                 camera_centres_in_obj: np.ndarray | None = None,
                 window_size=(900, 640), point_colours: np.ndarray | None = None, mesh=None,
                 table_z: float | None = None, unit: str = "units") -> dict:
    """Render the scene once per requested view and write PNGs.

    Parameters
    ----------
    paths : dict view -> output path; views ``"side"`` and ``"top"`` frame the object and the disk,
        ``"cameras"`` is a top view zoomed out to include the camera centres.
    points_in_obj : (n, 3) reconstructed points.
    c_in_obj : (3,) the point of the object frame on the rotation axis at the table origin.
    segments_in_obj : (m, 2, 3) segment endpoints, optional.
    truth_in_obj : (k, 3) true points already expressed in the estimate's frame, optional.
    camera_centres_in_obj : (n_frames, 3) camera centre of each frame, optional.
    window_size : (width, height) pixels.
    point_colours : (n, 3) uint8 RGB of the points, optional (else blue).
    mesh : ``(vertices (v, 3), faces (f, 3), vertex colours (v, 3) uint8 or None)``, optional.
    table_z : height of the disk's top (:func:`table_height`), None: no disk.
    unit : the length unit on the axes.

    Returns
    -------
    dict with ``disk_radius``, ``disk_centre`` (object frame; None without a disk) and the views
    written.
    """
    unknown = set(paths) - {"side", "top", "cameras"}
    if unknown:
        raise ValueError(f"views must be 'side', 'top' or 'cameras', got {sorted(unknown)}")
    has_cams = camera_centres_in_obj is not None and len(camera_centres_in_obj) > 0
    if "cameras" in paths and not has_cams:
        raise ValueError("the 'cameras' view needs camera_centres_in_obj")
    pv = _pyvista()
    c = np.asarray(c_in_obj, float)
    geometry = [np.asarray(points_in_obj, float).reshape(-1, 3)]
    if mesh is not None:
        geometry.append(np.asarray(mesh[0], float))
    if segments_in_obj is not None:
        geometry.append(np.asarray(segments_in_obj, float).reshape(-1, 3))
    if truth_in_obj is not None:
        geometry.append(truth_in_obj)
    scene_pts = np.concatenate(geometry)
    radius = disk_radius(scene_pts, c[:2])
    thickness = DISK_THICKNESS * radius
    disk_centre = None if table_z is None else np.array([c[0], c[1], table_z])
    base = c[2] if table_z is None else table_z
    z_lo = min(base - thickness, scene_pts[:, 2].min() if len(scene_pts) else base)
    z_hi = max(base + thickness, scene_pts[:, 2].max() if len(scene_pts) else base)
    z_pad = 0.1 * (z_hi - z_lo)
    axis_ends = np.array([[c[0], c[1], z_lo - z_pad], [c[0], c[1], z_hi + z_pad]])
    boxes = [scene_pts, axis_ends]
    if disk_centre is not None:
        boxes.append(disk_centre + radius * np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 0.0]]))
    object_box = np.concatenate(boxes)
    plotter = pv.Plotter(off_screen=True, window_size=list(window_size))
    try:
        plotter.set_background("white")
        if disk_centre is not None:
            plotter.add_mesh(pv.Cylinder(center=disk_centre - [0.0, 0.0, thickness / 2],
                                         direction=(0, 0, 1), radius=radius, height=thickness,
                                         resolution=96), color=DISK_COLOUR, opacity=0.5)
        plotter.add_mesh(pv.Line(axis_ends[0], axis_ends[1]), color="black", line_width=2)
        if mesh is not None:
            surface = pv.PolyData(np.asarray(mesh[0], float),
                                  np.c_[np.full(len(mesh[1]), 3), np.asarray(mesh[1])].ravel())
            if mesh[2] is not None:
                surface.point_data["rgb"] = np.asarray(mesh[2], np.uint8)
                plotter.add_mesh(surface, scalars="rgb", rgb=True, opacity=0.85)
            else:
                plotter.add_mesh(surface, color="lightgray", opacity=0.85)
        if truth_in_obj is not None and len(truth_in_obj):
            plotter.add_points(pv.PolyData(truth_in_obj), color=TRUTH_COLOUR, point_size=6,
                               render_points_as_spheres=True)
        if len(points_in_obj) and point_colours is not None:
            cloud = pv.PolyData(np.asarray(points_in_obj, float))
            cloud.point_data["rgb"] = np.asarray(point_colours, np.uint8)
            plotter.add_points(cloud, scalars="rgb", rgb=True, point_size=9,
                               render_points_as_spheres=True)
        elif len(points_in_obj):
            plotter.add_points(pv.PolyData(points_in_obj), color=POINT_COLOUR, point_size=9,
                               render_points_as_spheres=True)
        if segments_in_obj is not None and len(segments_in_obj):
            plotter.add_mesh(pv.line_segments_from_points(segments_in_obj.reshape(-1, 3)),
                             color=SEGMENT_COLOUR, line_width=3)
        if has_cams:
            plotter.add_points(pv.PolyData(camera_centres_in_obj), color=CAMERA_COLOUR, point_size=10,
                               render_points_as_spheres=True)
            if len(camera_centres_in_obj) > 1:
                plotter.add_mesh(pv.lines_from_points(camera_centres_in_obj), color=CAMERA_COLOUR,
                                 line_width=1)
        plotter.show_bounds(xtitle=f"x ({unit})", ytitle=f"y ({unit})", ztitle=f"z ({unit})",
                            color="black", font_size=10, location="outer", grid=False)
        plotter.enable_parallel_projection()
        aspect = window_size[0] / window_size[1]
        for view, path in paths.items():
            if view == "cameras":
                _frame_view(plotter, np.concatenate([object_box, camera_centres_in_obj]), "top",
                            aspect)
            else:
                _frame_view(plotter, object_box, view, aspect)
            plotter.render()  # the camera changed: render before reading the frame buffer
            plotter.screenshot(str(path))
    finally:
        plotter.close()
    return {"disk_radius": radius if disk_centre is not None else None,
            "disk_centre": disk_centre, "views": sorted(paths), "axis_ends": axis_ends}
