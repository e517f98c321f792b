"""Files of the calibration: the image folder in, ``calib.json`` and OpenCV FileStorage YAML out.

Every output is written to a temporary file in its destination folder; :func:`commit` renames them
into place only after all of them were written, so a failure leaves no half-written output.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np

from reconstruct.output.files import temp_beside
# the image folder reader is shared with turntable-scan
from reconstruct.features.images import IMAGE_SUFFIXES, list_images, read_image, read_images  # noqa: F401


def _temp_beside(path, suffix: str) -> str:
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise ValueError(f"the folder of {path} does not exist")
    fd, tmp = temp_beside(d, suffix=suffix)
    os.close(fd)
    return tmp


def stage_json(path, data: dict) -> str:
    """Write ``data`` as JSON to a temporary file beside ``path``; return the temporary name."""
    tmp = _temp_beside(path, ".json")
    try:
        with open(tmp, "w") as f:
            json.dump(data, f, indent=1, allow_nan=False)
            f.write("\n")
    except BaseException:
        os.unlink(tmp)
        raise
    return tmp


def stage_opencv_yaml(path, calib: dict) -> str:
    """Write the OpenCV FileStorage YAML of a ``calib.json`` dict to a temporary file beside
    ``path``; return the temporary name.

    Nodes: ``image_width``, ``image_height`` (int), ``camera_matrix`` (3x3 double),
    ``distortion_coefficients`` (1x5 double, ``k1 k2 p1 p2 k3``; 1x8 with ``k4 k5 k6`` for FULL_OPENCV), ``avg_reprojection_error``
    (double, pixels): the names OpenCV's calibration sample writes and reads.
    """
    tmp = _temp_beside(path, ".yaml")
    try:
        fs = cv2.FileStorage(tmp, cv2.FILE_STORAGE_WRITE)
        if not fs.isOpened():
            raise OSError(f"OpenCV cannot write {tmp}")
        fs.write("image_width", int(calib["image_size"][0]))
        fs.write("image_height", int(calib["image_size"][1]))
        fs.write("camera_matrix", np.asarray(calib["K"], np.float64))
        fs.write("distortion_coefficients", np.asarray(calib["dist"], np.float64).reshape(1, -1))
        fs.write("avg_reprojection_error", float(calib["rms_px"]))
        fs.release()
    except BaseException:
        os.unlink(tmp)
        raise
    return tmp


def commit(staged: dict) -> None:
    """Rename staged temporary files into place: ``{final_path: temp_path}``."""
    for final, tmp in staged.items():
        os.replace(tmp, final)


def discard(staged: dict) -> None:
    """Remove staged temporary files that still exist."""
    for tmp in staged.values():
        if os.path.exists(tmp):
            os.unlink(tmp)
