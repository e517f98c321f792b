"""Image folders in: the one reader both commands use.

A folder's images are its files with an image suffix, in natural name order (``frame_2`` before
``frame_10``), all of one size, read as grey. OpenCV's own log is silenced while decoding, so a file
it cannot decode gives one clear ``ValueError``, not OpenCV's warnings on stderr.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".pbm", ".webp")


def _natural_key(path: Path):
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


def list_images(images_dir) -> list[Path]:
    """Image files (by suffix, :data:`IMAGE_SUFFIXES`) directly in ``images_dir``, in natural order.

    Raises
    ------
    ValueError
        ``images_dir`` is not a directory, or holds no image file.
    """
    d = Path(images_dir)
    if not d.is_dir():
        raise ValueError(f"{images_dir} is not a directory of images")
    paths = sorted((p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                   key=_natural_key)
    if not paths:
        raise ValueError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {images_dir}")
    return paths


def read_image(path, eight_bit: bool = False) -> np.ndarray:
    """A grey ``(H, W)`` image: uint8, or with ``eight_bit=False`` uint8 or uint16 as stored.

    Raises
    ------
    ValueError
        The file is empty or OpenCV cannot decode it.
    """
    p = Path(path)
    if p.stat().st_size == 0:
        raise ValueError(f"image file {p} is empty")
    flags = cv2.IMREAD_GRAYSCALE if eight_bit else cv2.IMREAD_ANYDEPTH | cv2.IMREAD_GRAYSCALE
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        image = cv2.imread(str(p), flags)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if image is None or image.size == 0:
        raise ValueError(f"image file {p} cannot be read as an image")
    return image


def read_images(paths, eight_bit: bool = False) -> list[np.ndarray]:
    """:func:`read_image` of every path; all images must have one size (ValueError naming the
    first that differs)."""
    images = []
    for p in paths:
        image = read_image(p, eight_bit)
        if images and image.shape != images[0].shape:
            raise ValueError(f"image {p} is {image.shape[1]}x{image.shape[0]} pixels, {paths[0]} is "
                             f"{images[0].shape[1]}x{images[0].shape[0]}: all images must have one size")
        images.append(image)
    return images
