"""The planar dot-grid calibration target.

A :class:`DotGrid` is ``rows x cols`` dark dots of diameter ``dot_diameter`` on a square lattice of
centre spacing ``pitch``; lengths are millimetres. Its object frame follows docs/conventions.md:

* origin at the centre of the grid (the centre dot when ``rows`` and ``cols`` are odd; for an even
  count there is no dot at the origin, it lies half a pitch between the middle dots),
* ``x`` along the columns (increasing column index), ``y`` along the rows (increasing row index),
* ``z = x × y``, so ``z = 0`` on the grid plane and ``+z`` points out of the printed side, towards a
  camera that sees the dots.

Seen by such a camera the grid is therefore *not* read like an image: with columns increasing to the
right, rows increase **upwards** (dot ``(row 0, col 0)`` is at the bottom left). Dot ``(row, col)`` has
index ``row * cols + col`` (row-major) in every ``(rows*cols, ...)`` array of the project.

The other targets the calibration reads share that frame (origin at the centre of the points,
``x`` along the columns, ``y`` along the rows, ``+z`` towards the camera, index ``row * cols + col``):

* :class:`CircleGrid` -- the same lattice as :class:`DotGrid`, found by OpenCV's
  ``findCirclesGrid`` (``kind = "circles"``);
* :class:`AsymmetricCircleGrid` -- OpenCV's asymmetric circle grid: ``rows`` rows of ``cols``
  circles, row ``r`` shifted by half the in-row spacing when odd; centres ``((2 c + r % 2) d, r d)``
  with ``d = pitch_mm`` (OpenCV's convention: ``d`` is the row spacing and half the in-row spacing);
* :class:`Chessboard` -- ``rows x cols`` *inner* corners of squares of side ``pitch_mm``;
* :class:`CharucoBoard` -- OpenCV's ChArUco board of ``rows x cols`` *squares* with ArUco markers of
  one dictionary in the white squares; its points are the ``(rows-1) x (cols-1)`` inner corners.

Every target has ``kind``, ``rows``, ``cols`` (of its points), ``n_dots`` (its number of points),
``pitch_mm`` (nearest-lattice spacing used to scale gates), ``dot_radius_mm`` (None for corners: no
eccentricity bias) and ``points_in_obj()``.

Command-line strings are parsed by :func:`parse_grid` (``"7x7"`` = ROWS x COLS) and
:func:`parse_length_mm` (``"19mm"``, ``"1.9cm"``, ``"0.75in"``, a bare ``"19"`` = mm), the parsers
every command shares (:mod:`reconstruct.output.command`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from reconstruct.output.command import MM_PER_UNIT, parse_grid, parse_length_mm  # noqa: F401 (the parsers of this module's API)


def _check_fields(target, counts, lengths, min_count=2) -> None:
    """ValueError naming the first field of ``target`` out of range: ``counts`` integers >=
    ``min_count``, ``lengths`` finite and > 0."""
    kind = type(target).__name__
    for name in counts:
        value = getattr(target, name)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < min_count:
            raise ValueError(f"{kind}.{name} must be an integer >= {min_count}, got {value!r}")
    for name in lengths:
        value = getattr(target, name)
        if not (isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
                and np.isfinite(value) and value > 0):
            raise ValueError(f"{kind}.{name} must be a finite length > 0, got {value!r}")


class _Lattice:
    """``rows x cols`` points on a square lattice of spacing ``pitch_mm``, centred (see the module
    notes); the shared part of :class:`DotGrid`, :class:`CircleGrid` and :class:`Chessboard`."""

    @property
    def n_dots(self) -> int:
        """Number of points, ``rows * cols``."""
        return self.rows * self.cols

    def index(self, row, col):
        """Row-major point index ``row * cols + col`` (ints or integer arrays)."""
        return np.asarray(row) * self.cols + np.asarray(col)

    def rows_cols(self) -> np.ndarray:
        """``(rows*cols, 2)`` int array of ``(row, col)`` of every point, in index order."""
        row, col = np.divmod(np.arange(self.n_dots), self.cols)
        return np.stack([row, col], axis=1)

    def points_in_obj(self) -> np.ndarray:
        """``(rows*cols, 3)`` point positions in the object frame, millimetres, ``z = 0``."""
        rc = self.rows_cols().astype(float)
        x_mm = (rc[:, 1] - 0.5 * (self.cols - 1)) * self.pitch_mm
        y_mm = (rc[:, 0] - 0.5 * (self.rows - 1)) * self.pitch_mm
        return np.stack([x_mm, y_mm, np.zeros_like(x_mm)], axis=1)


@dataclass(frozen=True)
class DotGrid(_Lattice):
    """A ``rows x cols`` grid of dots, lengths in millimetres (the paper's target, found by
    :mod:`calib.detect` and :mod:`calib.grid`).

    Parameters
    ----------
    rows, cols : int
        Number of dot rows (along object ``y``) and columns (along object ``x``), each >= 2.
    pitch_mm : float
        Centre-to-centre spacing of neighbouring dots, > 0.
    dot_diameter_mm : float
        Diameter of one dot, ``0 < dot_diameter_mm < pitch_mm`` (dots must not touch).
    """

    rows: int
    cols: int
    pitch_mm: float
    dot_diameter_mm: float
    kind = "dots"

    def __post_init__(self):
        _check_fields(self, ("rows", "cols"), ("pitch_mm", "dot_diameter_mm"))
        if self.dot_diameter_mm >= self.nearest_mm:
            raise ValueError(f"{type(self).__name__}.dot_diameter_mm ({self.dot_diameter_mm}) must be "
                             f"smaller than the centre spacing ({self.nearest_mm:g} mm): the dots "
                             "would touch")

    @property
    def nearest_mm(self) -> float:
        """Distance between neighbouring centres, millimetres."""
        return float(self.pitch_mm)

    @property
    def dot_radius_mm(self) -> float:
        return 0.5 * self.dot_diameter_mm


@dataclass(frozen=True)
class CircleGrid(DotGrid):
    """The :class:`DotGrid` lattice found by OpenCV's ``findCirclesGrid`` (symmetric grid)."""

    kind = "circles"


@dataclass(frozen=True)
class AsymmetricCircleGrid(DotGrid):
    """OpenCV's asymmetric circle grid: ``rows`` rows of ``cols`` circles, odd rows shifted by
    ``pitch_mm``; circle ``(r, c)`` at ``((2 c + r % 2) pitch, r pitch)`` before centring, so
    neighbouring rows are ``pitch_mm`` apart, circles in a row ``2 pitch_mm`` and the nearest
    centres ``sqrt(2) pitch_mm`` (OpenCV's ``calibration.cpp`` and ``gen_pattern.py`` convention)."""

    kind = "asymmetric-circles"

    def __post_init__(self):
        super().__post_init__()
        if self.rows % 2 == 0:
            # with an even number of rows the same circles are also (rows/2) x (2 cols) such a
            # grid read along the columns; OpenCV's findCirclesGrid then returns a mixed-up order
            # (a rendered 6x4 grid: homography residual 59 px)
            raise ValueError(f"an asymmetric circle grid needs an odd number of rows (OpenCV's "
                             f"4x11 pattern has 11), got {self.rows}x{self.cols}")

    @property
    def nearest_mm(self) -> float:
        return float(np.sqrt(2.0) * self.pitch_mm)

    def points_in_obj(self) -> np.ndarray:
        rc = self.rows_cols().astype(float)
        x_mm = (2.0 * rc[:, 1] + rc[:, 0] % 2) * self.pitch_mm
        y_mm = rc[:, 0] * self.pitch_mm
        xy = np.stack([x_mm, y_mm], axis=1)
        xy -= 0.5 * (xy.min(axis=0) + xy.max(axis=0))
        return np.c_[xy, np.zeros(len(xy))]


@dataclass(frozen=True)
class Chessboard(_Lattice):
    """A chessboard of ``(rows+1) x (cols+1)`` squares of side ``pitch_mm``; its points are the
    ``rows x cols`` inner corners (OpenCV's ``patternSize`` is ``(cols, rows)``)."""

    rows: int
    cols: int
    pitch_mm: float
    kind = "chessboard"
    dot_diameter_mm = None
    dot_radius_mm = None

    def __post_init__(self):
        _check_fields(self, ("rows", "cols"), ("pitch_mm",))


#: ArUco dictionaries by the name OpenCV gives them without its ``DICT_`` prefix
ARUCO_DICTIONARIES = tuple(sorted(name[5:] for name in dir(cv2.aruco) if name.startswith("DICT_")
                                  and name.upper() == name))


def parse_dictionary(text: str) -> str:
    """``"5x5_100"``, ``"DICT_5X5_100"`` -> ``"5X5_100"``; ValueError naming the choices otherwise."""
    name = str(text).strip().upper()
    name = name[5:] if name.startswith("DICT_") else name
    if name not in ARUCO_DICTIONARIES:
        raise ValueError(f"unknown ArUco dictionary {text!r}; expected one of "
                         f"{', '.join(ARUCO_DICTIONARIES)}")
    return name


@dataclass(frozen=True)
class CharucoBoard:
    """OpenCV's ChArUco board: ``rows x cols`` squares of side ``pitch_mm``, ArUco markers of side
    ``marker_mm`` from ``dictionary`` (e.g. ``"5X5_100"``) in the white squares. Its points are the
    ``(rows-1) x (cols-1)`` inner corners; OpenCV's corner id ``k`` (row ``k // (cols-1)`` counted
    down the printed board) is our point ``(rows - 2 - k // (cols-1), k % (cols-1))``, so that
    ``+y`` runs up the printed board and ``+z`` out of it, as for every target."""

    squares_rows: int
    squares_cols: int
    pitch_mm: float
    marker_mm: float
    dictionary: str
    kind = "charuco"
    dot_diameter_mm = None
    dot_radius_mm = None

    def __post_init__(self):
        _check_fields(self, ("squares_rows", "squares_cols"), ("pitch_mm", "marker_mm"), min_count=3)
        if self.marker_mm >= self.pitch_mm:
            raise ValueError(f"CharucoBoard.marker_mm ({self.marker_mm}) must be smaller than "
                             f"pitch_mm ({self.pitch_mm}), the square it sits in")
        parse_dictionary(self.dictionary)
        n_markers = (self.squares_rows * self.squares_cols) // 2
        size = cv2.aruco.getPredefinedDictionary(self.aruco_dictionary_id).bytesList.shape[0]
        if n_markers > size:
            raise ValueError(f"a {self.squares_rows}x{self.squares_cols} ChArUco board needs "
                             f"{n_markers} markers, dictionary {self.dictionary} has {size}")

    @property
    def rows(self) -> int:
        return self.squares_rows - 1

    @property
    def cols(self) -> int:
        return self.squares_cols - 1

    @property
    def n_dots(self) -> int:
        return self.rows * self.cols

    @property
    def aruco_dictionary_id(self) -> int:
        return getattr(cv2.aruco, "DICT_" + parse_dictionary(self.dictionary))

    def opencv_board(self):
        """The ``cv2.aruco.CharucoBoard`` (lengths in millimetres)."""
        return cv2.aruco.CharucoBoard((self.squares_cols, self.squares_rows), float(self.pitch_mm),
                                      float(self.marker_mm),
                                      cv2.aruco.getPredefinedDictionary(self.aruco_dictionary_id))

    def point_of_opencv_id(self, ids) -> np.ndarray:
        """Our point index of OpenCV's ChArUco corner ids (see the class notes)."""
        row_down, col = np.divmod(np.asarray(ids, int), self.cols)
        return (self.rows - 1 - row_down) * self.cols + col

    def index(self, row, col):
        return np.asarray(row) * self.cols + np.asarray(col)

    def points_in_obj(self) -> np.ndarray:
        """``(rows*cols, 3)`` inner corners in the object frame, millimetres, ``z = 0``."""
        row, col = np.divmod(np.arange(self.n_dots), self.cols)
        x_mm = (col - 0.5 * (self.cols - 1)) * self.pitch_mm
        y_mm = (row - 0.5 * (self.rows - 1)) * self.pitch_mm
        return np.stack([x_mm, y_mm, np.zeros_like(x_mm)], axis=1)


#: ``--target`` names
TARGET_KINDS = ("dots", "circles", "asymmetric-circles", "chessboard", "charuco")


def make_target(kind: str, grid: tuple, pitch_mm: float, *, dot_diameter_mm=None, marker_mm=None,
                dictionary=None):
    """The target of a ``--target`` name (see :data:`TARGET_KINDS`).

    ``grid`` is ``(rows, cols)``: dots or circles; inner corners for ``chessboard``; squares for
    ``charuco``. ``dot_diameter_mm`` defaults to half ``pitch_mm``; ``marker_mm`` to three quarters of
    it. ValueError naming the problem (``charuco`` needs ``dictionary``).
    """
    rows, cols = grid
    if kind in ("dots", "circles", "asymmetric-circles"):
        cls = {"dots": DotGrid, "circles": CircleGrid, "asymmetric-circles": AsymmetricCircleGrid}[kind]
        return cls(rows, cols, pitch_mm, dot_diameter_mm if dot_diameter_mm is not None else 0.5 * pitch_mm)
    if kind == "chessboard":
        return Chessboard(rows, cols, pitch_mm)
    if kind == "charuco":
        if dictionary is None:
            raise ValueError("a charuco target needs --dictionary (e.g. 5X5_100)")
        return CharucoBoard(rows, cols, pitch_mm, marker_mm if marker_mm is not None else 0.75 * pitch_mm,
                            dictionary)
    raise ValueError(f"unknown target {kind!r}; expected one of {', '.join(TARGET_KINDS)}")


def dot_grid_from_strings(grid: str, pitch: str, dot_diameter: str) -> DotGrid:
    """Build a :class:`DotGrid` from command-line strings, e.g. ``("7x7", "19mm", "9.5mm")``."""
    rows, cols = parse_grid(grid)
    return DotGrid(rows, cols, parse_length_mm(pitch), parse_length_mm(dot_diameter))
