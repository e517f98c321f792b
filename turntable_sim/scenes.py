"""Scenes: the dot-grid target, points on sphere / cube / can surfaces, and line segments.

All structure is in the object frame. Shapes are centred on the object origin with ``z`` up, so
with ``c = 0`` the rotation axis passes through the shape's centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SHAPES = ("sphere", "cube", "can")


@dataclass(frozen=True)
class GridSpec:
    """A planar target of dark circular dots on a white sheet, lying in the object plane ``z = 0``.

    Attributes
    ----------
    rows, cols : number of dot rows (along ``y``) and columns (along ``x``).
    pitch : centre-to-centre dot spacing (``units``).
    dot_diameter : dot diameter (``units``), less than ``pitch``.
    margin : white border around the outer dot centres (``units``).
    units : length unit name, e.g. ``"mm"``.
    """

    rows: int = 7
    cols: int = 7
    pitch: float = 19.0
    dot_diameter: float = 9.5
    margin: float = 9.5
    units: str = "mm"

    def __post_init__(self):
        if int(self.rows) != self.rows or int(self.cols) != self.cols or self.rows < 1 or self.cols < 1:
            raise ValueError(f"grid rows and cols must be positive integers, got {self.rows}x{self.cols}")
        if not (self.pitch > 0 and 0 < self.dot_diameter < self.pitch):
            raise ValueError(f"grid needs pitch > 0 and 0 < dot_diameter < pitch, got pitch "
                             f"{self.pitch}, dot_diameter {self.dot_diameter}")
        if not self.margin >= self.dot_diameter / 2:
            raise ValueError(f"grid margin must be >= dot_diameter / 2 = {self.dot_diameter / 2}, "
                             f"got {self.margin}")

    @property
    def radius(self) -> float:
        return self.dot_diameter / 2.0

    @property
    def half_extent(self) -> tuple[float, float]:
        """Half width (x) and half height (y) of the white sheet (``units``)."""
        return ((self.cols - 1) * self.pitch / 2 + self.margin,
                (self.rows - 1) * self.pitch / 2 + self.margin)

    def points(self) -> np.ndarray:
        """Dot centres ``(rows * cols, 3)`` in the object frame; index ``i = row * cols + col``,
        ``x = (col - (cols-1)/2) pitch``, ``y = (row - (rows-1)/2) pitch``, ``z = 0``."""
        r, c = np.meshgrid(np.arange(self.rows), np.arange(self.cols), indexing="ij")
        x = (c.ravel() - (self.cols - 1) / 2.0) * self.pitch
        y = (r.ravel() - (self.rows - 1) / 2.0) * self.pitch
        return np.column_stack([x, y, np.zeros_like(x)])

    def to_dict(self) -> dict:
        return {"rows": int(self.rows), "cols": int(self.cols), "pitch": float(self.pitch),
                "dot_diameter": float(self.dot_diameter), "margin": float(self.margin),
                "units": self.units}


@dataclass(frozen=True)
class Shape:
    """A convex solid centred on the object origin.

    Attributes
    ----------
    kind : "sphere" (``size`` = diameter), "cube" (``size`` = side) or "can" (a cylinder along
        ``z`` of diameter ``size`` and height ``height``).
    size : scene units.
    height : can height (scene units); ignored for sphere and cube.
    """

    kind: str = "sphere"
    size: float = 100.0
    height: float = 0.0

    def __post_init__(self):
        if self.kind not in SHAPES:
            raise ValueError(f"shape must be one of {SHAPES}, got {self.kind!r}")
        if not self.size > 0:
            raise ValueError(f"shape size must be positive, got {self.size}")
        if self.kind == "can" and not self.height > 0:
            raise ValueError(f"a can needs a positive height, got {self.height}")

    @property
    def bounding_radius(self) -> float:
        """Radius of the smallest origin-centred sphere holding the solid (scene units)."""
        if self.kind == "sphere":
            return self.size / 2.0
        if self.kind == "cube":
            return self.size * np.sqrt(3.0) / 2.0
        return float(np.hypot(self.size / 2.0, self.height / 2.0))

    @property
    def surface_area(self) -> float:
        """Surface area (scene units squared)."""
        if self.kind == "sphere":
            return float(np.pi * self.size ** 2)
        if self.kind == "cube":
            return 6.0 * self.size ** 2
        r = self.size / 2.0
        return float(2 * np.pi * r * self.height + 2 * np.pi * r * r)

    @property
    def bottom_z(self) -> float:
        """Lowest ``z`` of the solid in the object frame."""
        return -(self.height if self.kind == "can" else self.size) / 2.0

    def outline_points(self) -> np.ndarray:
        """Points ``(k, 3)`` whose projections bound the solid's image (up to a pixel or two):
        points along the cube's edges, the can's rims, 2000 points on a sphere 0.5 % larger
        than the ball."""
        if self.kind == "cube":
            # Points along the 12 edges (not only the corners): edges curve under distortion.
            a = self.size / 2.0
            s = np.linspace(-a, a, 17)
            edges = []
            for axis in range(3):
                for u in (-a, a):
                    for w in (-a, a):
                        e = np.empty((len(s), 3))
                        e[:, axis] = s
                        e[:, (axis + 1) % 3], e[:, (axis + 2) % 3] = u, w
                        edges.append(e)
            return np.vstack(edges)
        if self.kind == "can":
            phi = np.linspace(0, 2 * np.pi, 256, endpoint=False)
            r, h = self.size / 2.0 * 1.0001, self.height / 2.0
            rim = np.column_stack([r * np.cos(phi), r * np.sin(phi), np.ones_like(phi)])
            return np.vstack([rim * [1, 1, h], rim * [1, 1, -h]])
        k = np.arange(2000) + 0.5
        z = 1 - 2 * k / 2000
        phi = np.pi * (1 + 5 ** 0.5) * k
        rxy = np.sqrt(1 - z * z)
        return 1.005 * self.size / 2.0 * np.column_stack([rxy * np.cos(phi), rxy * np.sin(phi), z])

    def normals(self, points: np.ndarray) -> np.ndarray:
        """Outward unit normals ``(n, 3)`` at surface points ``(n, 3)`` (edges: the face whose
        coordinate is largest in magnitude)."""
        p = np.asarray(points, float)
        if self.kind == "sphere":
            n = p.copy()
        elif self.kind == "cube":
            k = np.argmax(np.abs(p), axis=1)
            n = np.zeros_like(p)
            n[np.arange(len(p)), k] = np.sign(p[np.arange(len(p)), k])
        else:
            r, h = self.size / 2.0, self.height / 2.0
            on_cap = np.abs(p[:, 2]) / h >= np.hypot(p[:, 0], p[:, 1]) / r
            n = np.where(on_cap[:, None], np.column_stack([0 * p[:, 0], 0 * p[:, 0], np.sign(p[:, 2])]),
                         np.column_stack([p[:, 0], p[:, 1], 0 * p[:, 0]]))
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def sample_surface(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` points ``(n, 3)`` uniformly distributed over the surface."""
        if self.kind == "sphere":
            v = rng.normal(size=(n, 3))
            return self.size / 2.0 * v / np.linalg.norm(v, axis=1, keepdims=True)
        if self.kind == "cube":
            a = self.size / 2.0
            face = rng.integers(0, 6, n)
            p = rng.uniform(-a, a, (n, 3))
            axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
            p[np.arange(n), axis] = sign * a
            return p
        r, h = self.size / 2.0, self.height / 2.0
        area_side, area_cap = 2 * np.pi * r * 2 * h, np.pi * r * r
        part = rng.choice(3, n, p=np.array([area_side, area_cap, area_cap]) / (area_side + 2 * area_cap))
        phi = rng.uniform(0, 2 * np.pi, n)
        rad = np.where(part == 0, r, r * np.sqrt(rng.uniform(0, 1, n)))
        z = np.where(part == 0, rng.uniform(-h, h, n), np.where(part == 1, h, -h))
        return np.column_stack([rad * np.cos(phi), rad * np.sin(phi), z])

    def surface_distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance ``(n,)`` of points ``(n, 3)`` from the solid's surface (scene units)."""
        p = np.asarray(points, float)
        if self.kind == "sphere":
            return np.abs(np.linalg.norm(p, axis=1) - self.size / 2.0)
        half = (np.full(3, self.size / 2.0) if self.kind == "cube"
                else np.array([self.size / 2.0, self.height / 2.0]))
        q = np.abs(p) if self.kind == "cube" else np.column_stack(
            [np.hypot(p[:, 0], p[:, 1]), np.abs(p[:, 2])])
        d = q - half                       # a box (cube) or a rectangle in (radius, |z|) (can)
        outside = np.linalg.norm(np.maximum(d, 0.0), axis=1)
        return np.abs(outside + np.minimum(np.max(d, axis=1), 0.0))

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "size": float(self.size)}
        if self.kind == "can":
            d["height"] = float(self.height)
        return d


def spread_points(shape: Shape, n: int, min_separation: float, rng: np.random.Generator,
                  max_tries: int = 200) -> np.ndarray:
    """``n`` surface points ``(n, 3)`` no closer than ``min_separation`` to each other (dart
    throwing), so that blobs drawn around them do not merge. Raises ``ValueError`` if ``n`` does
    not fit."""
    if n < 1:
        raise ValueError(f"the number of points must be >= 1, got {n}")
    # Random sequential placement of discs of diameter min_separation saturates near 55 % of
    # the area; ask for at most half of the area's worth of discs.
    n_max = int(0.5 * shape.surface_area / (np.pi * (min_separation / 2.0) ** 2))
    if n > n_max:
        raise ValueError(f"cannot place {n} points at least {min_separation:g} apart on a "
                         f"{shape.kind} of size {shape.size:g} (at most about {n_max}): use fewer "
                         "points or a smaller blob radius")
    pts = np.zeros((0, 3))
    for _ in range(max_tries):
        cand = shape.sample_surface(4 * n, rng)
        for p in cand:
            if pts.shape[0] == 0 or np.min(np.sum((pts - p) ** 2, axis=1)) >= min_separation ** 2:
                pts = np.vstack([pts, p])
                if pts.shape[0] == n:
                    return pts
    raise ValueError(f"cannot place {n} points at least {min_separation} apart on a {shape.kind} of "
                     f"size {shape.size}: use fewer points or a smaller blob radius")


def cube_edge_segments(side: float) -> np.ndarray:
    """The 12 edges of an origin-centred cube plus 3 face diagonals (top, +x and +y faces):
    15 segments ``(15, 2, 3)``, as in the paper's figure 12 (15 segments)."""
    a = side / 2.0
    corners = np.array([[x, y, z] for z in (-a, a) for y in (-a, a) for x in (-a, a)])
    edges = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7),
             (0, 4), (1, 5), (2, 6), (3, 7)]
    diagonals = [(4, 7), (1, 7), (2, 7)]
    return np.array([[corners[i], corners[k]] for i, k in edges + diagonals])


def random_segments(n: int, size: float, min_length: float, rng: np.random.Generator) -> np.ndarray:
    """``n`` random segments ``(n, 2, 3)`` with endpoints in an origin-centred ball of diameter
    ``size`` and lengths at least ``min_length``."""
    if n < 1:
        raise ValueError(f"the number of segments must be >= 1, got {n}")
    if not 0 < min_length < size:
        raise ValueError(f"min_length must lie in (0, size = {size}), got {min_length}")
    out = []
    while len(out) < n:
        v = rng.normal(size=(2, 3))
        p = v / np.linalg.norm(v, axis=1, keepdims=True) * (size / 2) * rng.uniform(0, 1, (2, 1)) ** (1 / 3)
        if np.linalg.norm(p[1] - p[0]) >= min_length:
            out.append(p)
    return np.array(out)
