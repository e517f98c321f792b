"""What ``turntable-scan`` writes beside the solve: colours, the surface, the hand-off files.

:func:`scan_files` turns a usable :class:`~reconstruct.scan.result.ScanResult` and the images it came
from into the ``{name: content}`` set that :func:`reconstruct.output.export.write_all` writes
atomically, and the ``scan.json`` dict with ``loop`` and ``surface``:

* the points' colours (:mod:`reconstruct.features.colour`) in ``points.ply`` and ``points3D.txt``;
* the silhouettes (given with ``--masks``, else segmented: :mod:`reconstruct.scan.surface`) in
  ``masks/``, and their visual hull, coloured from the images, as ``mesh.ply``;
* ``transforms.json`` whose ``file_path`` s (and ``mask_path`` s) resolve from the output folder:
  relative paths to the input images, or with ``copy_images`` copies in ``images/`` beside it;
* the exports of :func:`reconstruct.output.export.export_files`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh

from reconstruct.features.colour import read_colour_image, result_colours
from reconstruct.features.images import list_images, read_images
from reconstruct.output.export import export_files
from reconstruct.scan.surface import (ViewCameras, hull_field, result_seeds, segment_object,
                                      temporal_range, vertex_colours, visual_hull)

#: folders inside the output folder: image copies (``copy_images``) and silhouettes.
IMAGES_FOLDER, MASKS_FOLDER = "images", "masks"


@dataclass(frozen=True)
class ScanProducts:
    """``files`` ``{name: str | bytes}`` to write, ``scan`` the ``scan.json`` dict, ``mesh`` the
    coloured surface (trimesh) or None, ``colours`` (n_points, 3) uint8 or None."""

    files: dict
    scan: dict
    mesh: trimesh.Trimesh | None = None
    colours: np.ndarray | None = None

    def report_surface(self):
        """The report's ``surface``: ``(vertices, faces, vertex colours)`` or None."""
        if self.mesh is None:
            return None
        return (np.asarray(self.mesh.vertices), np.asarray(self.mesh.faces),
                np.asarray(self.mesh.visual.vertex_colors)[:, :3])


def frame_paths(image_paths, out_dir, copy_images: bool) -> list[str]:
    """``file_path`` of every image as seen from ``out_dir``: ``images/<name>`` when the images
    are copied there, else the relative path from ``out_dir`` to the image (POSIX separators)."""
    if copy_images:
        return [f"{IMAGES_FOLDER}/{Path(p).name}" for p in image_paths]
    out = Path(out_dir).resolve()
    return [Path(os.path.relpath(Path(p).resolve(), out)).as_posix() for p in image_paths]


def read_masks(masks_dir, n_images: int, image_size) -> list[np.ndarray]:
    """The silhouettes of ``--masks DIR``: its images in natural order, one per input image, of the
    images' size; nonzero is the object. Raises ``ValueError`` otherwise."""
    paths = list_images(masks_dir)
    if len(paths) != n_images:
        raise ValueError(f"--masks {masks_dir} holds {len(paths)} images, expected one per input "
                         f"image ({n_images})")
    masks = [m > 0 for m in read_images(paths, eight_bit=True)]
    if masks[0].shape != (image_size[1], image_size[0]):
        raise ValueError(f"--masks {masks_dir}: the masks are {masks[0].shape[1]}x{masks[0].shape[0]}, "
                         f"the images {image_size[0]}x{image_size[1]}")
    return masks


def silhouettes(result, images) -> list:
    """Per model frame, the segmented silhouette (None where the frame has too few points)."""
    used = [images[int(j)] for j in result.frame_ids]
    motion = temporal_range(used)
    out = []
    for image, seeds in zip(used, result_seeds(result)):
        try:
            out.append(segment_object(image, seeds, motion))
        except ValueError:
            out.append(None)
    return out


def png(mask: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", mask.astype(np.uint8) * 255)
    if not ok:
        raise ValueError("a mask could not be encoded as PNG")
    return data.tobytes()


def surface_products(result, images, masks, given: bool):
    """``(files, summary, mesh)``: ``mesh.ply`` and the ``surface`` entry of ``scan.json``."""
    cameras = ViewCameras.of_result(result)
    used = [images[int(j)] for j in result.frame_ids]
    try:
        surface = visual_hull(masks, cameras, result.points_xyz)
    except ValueError as e:
        return {}, {"method": None, "message": str(e)}, None
    mesh = surface.mesh(vertex_colours(surface, used, cameras, masks))
    summary = dict(surface.summary(mesh.is_watertight), silhouettes="given" if given else "segmented",
                   **points_outside(result.points_xyz, masks, cameras))
    return {"mesh.ply": mesh.export(file_type="ply")}, summary, mesh


#: a reconstructed point this far outside some view's silhouette (pixels) is outside the hull
OUTSIDE_PX = 2.0
#: the fraction of points outside the hull above which the surface carries a warning
OUTSIDE_FRACTION_WARN = 0.05


def points_outside(points_xyz, masks, cameras) -> dict:
    """How many reconstructed points the visual hull leaves out. A visual hull contains the
    object, so every point of it lies inside every silhouette; a point more than ``OUTSIDE_PX``
    (tracker noise is a fraction of a pixel) outside one means a silhouette is too tight or a
    camera is off. ``{"points_outside": n, "points_checked": m}`` and a ``warning`` when more
    than ``OUTSIDE_FRACTION_WARN`` of them are outside."""
    phi = hull_field(np.asarray(points_xyz, float), masks, cameras, clamp_px=np.inf)
    n_out, n = int(np.sum(phi < -OUTSIDE_PX)), int(len(phi))
    out = {"points_outside": n_out, "points_checked": n}
    if n and n_out > OUTSIDE_FRACTION_WARN * n:
        out["warning"] = (f"{n_out} of {n} reconstructed points lie more than {OUTSIDE_PX:g} px "
                          "outside a silhouette: the surface is carved too far (a silhouette too "
                          "tight or a camera off); check masks/")
    return out


def scan_files(result, out_dir, image_paths=None, copy_images: bool = False, masks=None,
               loop=None) -> ScanProducts:
    """Every file of a scan (module docstring).

    Parameters
    ----------
    result : usable ScanResult.
    out_dir : the output folder the files will be written to (for the relative image paths).
    image_paths : list of paths, the k-th image is frame k; None for tracks input (no colours,
        no surface, no ``transforms.json``).
    copy_images : put copies of the images in ``images/`` and point ``transforms.json`` there.
    masks : list of (H, W) bool, one per image (:func:`read_masks`), or None to segment them.
    loop : the :class:`~reconstruct.scan.loop.LoopClosure` of the solve, or None.
    """
    scan = dict(result.to_json(), loop=None if loop is None else loop.summary(), surface=None)
    if image_paths is None:
        return ScanProducts(export_files(result, scan=scan), scan)
    images = [read_colour_image(p) for p in image_paths]
    frames = [int(j) for j in result.frame_ids]
    used_paths = [image_paths[j] for j in frames]
    colours = result_colours(result, images)
    given = masks is not None
    model_masks = [masks[j] for j in frames] if given else silhouettes(result, images)
    surface_files, scan["surface"], mesh = surface_products(result, images, model_masks, given)
    mask_names = [f"{MASKS_FOLDER}/{Path(p).stem}.png" for p in used_paths]
    have_masks = all(m is not None for m in model_masks)
    files = export_files(result, [Path(p).name for p in used_paths], colours,
                         frame_paths=frame_paths(used_paths, out_dir, copy_images),
                         mask_paths=mask_names if have_masks else None, scan=scan)
    files.update(surface_files)
    for name, m in zip(mask_names, model_masks):
        if m is not None:
            files[name] = png(m)
    if copy_images:
        for p in used_paths:
            files[f"{IMAGES_FOLDER}/{Path(p).name}"] = Path(p).read_bytes()
    return ScanProducts(files, scan, mesh, colours)
