"""Image folders in: the one reader both commands use.

A folder's images are its files with an image suffix, in natural name order (``frame_2`` before
``frame_10``), all of one size, read as grey. OpenCV's own log is silenced while decoding, so a file
it cannot decode gives one clear ``ValueError``, not OpenCV's warnings on stderr. 16-bit, palette and
CMYK files are read as OpenCV converts them to grey (16-bit kept as uint16 where asked, else scaled
to 8 bits); a PNG or JPEG cut short (no end chunk, or no end marker after its last scan) is
refused before decoding, because the JPEG decoder would return it with the missing rows made up,
and libpng and libjpeg write their complaints straight to stderr; an image with more pixels than
OpenCV decodes is refused naming its size.
"""

from __future__ import annotations

import re
import struct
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


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_START = b"\xff\xd8"
#: JPEG start-of-frame markers (baseline, progressive, lossless...; not DHT 0xc4, JPG 0xc8, DAC 0xcc)
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def stated_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` in pixels as a PNG's IHDR or a JPEG's start-of-frame states it (the
    header only, nothing decoded); None for other formats or a header it cannot find."""
    if data.startswith(PNG_SIGNATURE) and data[12:16] == b"IHDR" and len(data) >= 24:
        return struct.unpack(">II", data[16:24])
    if data.startswith(JPEG_START):
        i = 2
        while i + 9 <= len(data) and data[i] == 0xFF:
            marker = data[i + 1]
            if marker in _JPEG_SOF:
                height, width = struct.unpack(">HH", data[i + 5:i + 9])
                return width, height
            i += 2 + struct.unpack(">H", data[i + 2:i + 4])[0]
    return None


def is_truncated(data: bytes) -> bool:
    """A PNG with its header but without its whole IEND chunk (type and CRC), or a JPEG whose last
    end-of-image marker comes before its last start-of-scan (an embedded thumbnail's marker does not
    count): the file was cut short."""
    if data.startswith(PNG_SIGNATURE) and data[12:16] == b"IHDR":
        end = data.rfind(b"IEND")
        return end < 0 or len(data) < end + 8
    if data.startswith(JPEG_START):
        return data.rfind(b"\xff\xd9") < data.rfind(b"\xff\xda")
    return False


def read_image(path, eight_bit: bool = False) -> np.ndarray:
    """A grey ``(H, W)`` image: uint8, or with ``eight_bit=False`` uint8 or uint16 as stored.

    Raises
    ------
    ValueError
        The file is empty, cut short, larger than OpenCV decodes, or OpenCV cannot decode it.
    """
    p = Path(path)
    data = p.read_bytes()
    if not data:
        raise ValueError(f"image file {p} is empty")
    if is_truncated(data):
        raise ValueError(f"image file {p} is truncated (its end marker is missing): a partial copy?")
    flags = cv2.IMREAD_GRAYSCALE if eight_bit else cv2.IMREAD_ANYDEPTH | cv2.IMREAD_GRAYSCALE
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as err:
        if "CV_IO_MAX_IMAGE_PIXELS" not in str(err):
            raise ValueError(f"image file {p} cannot be read as an image ({' '.join(str(err).split())})") from None
        size = stated_size(data)
        pixels = f"{size[0]}x{size[1]} pixels" if size else "more pixels than OpenCV decodes"
        raise ValueError(f"image file {p} is too large: {pixels}, above OpenCV's limit "
                         "(CV_IO_MAX_IMAGE_PIXELS, 2^30 by default)") from None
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
