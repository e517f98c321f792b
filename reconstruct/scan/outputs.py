"""What ``turntable-scan`` writes beside the solve: colours, the hand-off files, the surface.

One function, :func:`scan_files`, turns a usable :class:`~reconstruct.scan.sfm.SfmResult` and the
images it came from into the ``{name: content}`` set that :func:`reconstruct.output.export.write_all`
writes atomically:

* the points' colours (:mod:`reconstruct.features.colour`) in ``points.ply`` and ``points3D.txt``;
* ``transforms.json`` whose ``file_path`` s resolve from the output folder: relative paths to the
  input images, or with ``copy_images`` copies in ``images/`` beside it;
* the exports of :func:`reconstruct.output.export.export_files`.
"""

from __future__ import annotations

import os
from pathlib import Path

from reconstruct.features.colour import read_colour_image, result_colours
from reconstruct.output.export import export_files

#: the folder ``copy_images`` puts the images in, inside the output folder.
IMAGES_FOLDER = "images"


def frame_paths(image_paths, out_dir, copy_images: bool) -> list[str]:
    """``file_path`` of every image as seen from ``out_dir``: ``images/<name>`` when the images
    are copied there, else the relative path from ``out_dir`` to the image (POSIX separators)."""
    if copy_images:
        return [f"{IMAGES_FOLDER}/{Path(p).name}" for p in image_paths]
    out = Path(out_dir).resolve()
    return [Path(os.path.relpath(Path(p).resolve(), out)).as_posix() for p in image_paths]


def scan_files(result, out_dir, image_paths=None, copy_images: bool = False) -> dict:
    """Every file of a scan as ``{name relative to out_dir: str | bytes}``.

    Parameters
    ----------
    result : usable SfmResult.
    out_dir : the output folder the files will be written to (for the relative image paths).
    image_paths : list of paths, the k-th image is frame k; None for tracks input (no colours, no
        ``transforms.json``).
    copy_images : put copies of the images in ``images/`` and point ``transforms.json`` there.
    """
    if image_paths is None:
        return export_files(result)
    frames = [int(j) for j in result.frame_ids]
    used_paths = [image_paths[j] for j in frames]
    colours = result_colours(result, [read_colour_image(p) for p in image_paths])
    files = export_files(result, [Path(p).name for p in used_paths], colours,
                         frame_paths=frame_paths(used_paths, out_dir, copy_images))
    if copy_images:
        for p in used_paths:
            files[f"{IMAGES_FOLDER}/{Path(p).name}"] = Path(p).read_bytes()
    return files
