"""Point tracks and line-segment tracks as flat arrays, and their CSV files.

The file formats are those of ``docs/conventions.md``:

* ``tracks.csv``: header ``frame,track,u,v``, one row per observation;
* ``segments.csv``: header ``frame,segment,u1,v1,u2,v2``.

``frame`` and the id column are non-negative integers; ``u, v`` are pixels (column, row, origin at
the centre of the top-left pixel). The only column allowed after the required ones is ``sigma`` in
``tracks.csv`` (the observation's standard deviation in pixels); any other column is an error, so a
misspelt or foreign column is never silently ignored.

Rules of reading (every violation raises ``ValueError`` naming the file, line and column):

* the required columns come first, in order, spelled exactly (lower case);
* the only extra column is ``sigma`` (tracks), at most once;
* every row has as many fields as the header; blank lines are skipped;
* ids are decimal integers ``>= 0``; coordinates are finite decimal numbers (no NaN, no inf);
  ``sigma`` is finite and ``> 0``;
* a ``(frame, id)`` pair appears at most once.

Rows may come in **any order** (a file sorted by track, as some tools write, is fine); the reader
keeps the file's order. The writer sorts rows by ``(frame, id)`` and writes each float in its
shortest exact form, so writing then reading returns the sorted arrays bit for bit. Writing is
atomic: a temporary file in the destination folder is renamed over the target, so a reader never
sees a half-written file.
"""

from __future__ import annotations

import csv
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reconstruct.output.files import temp_beside

TRACK_COLUMNS = ("frame", "track", "u", "v")
SEGMENT_COLUMNS = ("frame", "segment", "u1", "v1", "u2", "v2")

_INT_RE = re.compile(r"[+-]?\d+")
_FLOAT_RE = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
_NONFINITE = {"nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "+infinity", "-infinity"}


# -- in-memory containers ---------------------------------------------------------------------------
def _as_ids(name: str, values, n: int | None = None) -> np.ndarray:
    """Validate an id array: shape ``(N,)``, integer dtype, all ``>= 0``."""
    arr = np.asarray(values)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = "(N,)" if n is None else f"({n},)"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name} must be an integer array, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    if arr.size and arr.min() < 0:
        raise ValueError(f"{name} must be >= 0, got {arr.min()}")
    return arr


def _as_uv(name: str, values, n: int) -> np.ndarray:
    """Validate pixel coordinates: shape ``(N, 2)``, finite float64."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.size == 0 and n == 0:
        arr = arr.reshape(0, 2)
    if arr.shape != (n, 2):
        raise ValueError(f"{name} must have shape ({n}, 2), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def _first_duplicate(frame: np.ndarray, ids: np.ndarray) -> tuple[int, int] | None:
    """Positions ``(k1, k2)``, ``k1 < k2``, of a ``(frame, id)`` pair that occurs twice, or None."""
    if frame.size < 2:
        return None
    order = np.lexsort((np.arange(frame.size), ids, frame))
    f, i = frame[order], ids[order]
    dup = np.flatnonzero((f[1:] == f[:-1]) & (i[1:] == i[:-1]))
    if not dup.size:
        return None
    return int(order[dup[0]]), int(order[dup[0] + 1])


def _check_unique_pairs(frame: np.ndarray, ids: np.ndarray, id_name: str) -> None:
    """Raise ``ValueError`` naming the first ``(frame, id)`` pair that occurs twice."""
    dup = _first_duplicate(frame, ids)
    if dup is not None:
        k = dup[0]
        raise ValueError(f"(frame, {id_name}) = ({frame[k]}, {ids[k]}) occurs more than once "
                         f"(observations {dup[0]} and {dup[1]})")


@dataclass(frozen=True)
class Tracks:
    """Point observations as flat arrays.

    Attributes
    ----------
    frame : (N,) int64
        Frame index of each observation, ``>= 0``.
    track : (N,) int64
        Track (point) id of each observation, ``>= 0``.
    uv : (N, 2) float64
        Observed pixel position ``(u, v)`` = (column, row), origin at the centre of the top-left pixel.
    sigma : (N,) float64 or None
        Standard deviation of each observation in pixels, if known.

    Construction validates shapes, dtypes and values, and that no ``(frame, track)`` pair repeats;
    violations raise ``ValueError``. ``N = 0`` is allowed (no tracks).
    """

    frame: np.ndarray
    track: np.ndarray
    uv: np.ndarray
    sigma: np.ndarray | None = None

    def __post_init__(self):
        frame = _as_ids("frame", self.frame)
        n = frame.shape[0]
        track = _as_ids("track", self.track, n)
        uv = _as_uv("uv", self.uv, n)
        sigma = self.sigma
        if sigma is not None:
            sigma = np.asarray(sigma, dtype=np.float64)
            if sigma.shape != (n,):
                raise ValueError(f"sigma must have shape ({n},), got {sigma.shape}")
            if not np.all(np.isfinite(sigma) & (sigma > 0)):
                raise ValueError("sigma must be finite and > 0 (pixels)")
        _check_unique_pairs(frame, track, "track")
        object.__setattr__(self, "frame", frame)
        object.__setattr__(self, "track", track)
        object.__setattr__(self, "uv", uv)
        object.__setattr__(self, "sigma", sigma)

    def __len__(self) -> int:
        return int(self.frame.shape[0])

    @classmethod
    def empty(cls) -> "Tracks":
        """No observations."""
        return cls(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)))

    @property
    def n_tracks(self) -> int:
        """Number of distinct track ids."""
        return int(np.unique(self.track).size)

    def track_lengths(self) -> dict[int, int]:
        """Number of observations of each track id."""
        ids, counts = np.unique(self.track, return_counts=True)
        return {int(i): int(c) for i, c in zip(ids, counts)}

    def sorted(self) -> "Tracks":
        """The same observations ordered by ``(frame, track)``."""
        order = np.lexsort((self.track, self.frame))
        sigma = None if self.sigma is None else self.sigma[order]
        return Tracks(self.frame[order], self.track[order], self.uv[order], sigma)


@dataclass(frozen=True)
class Segments:
    """Line-segment observations as flat arrays.

    Attributes
    ----------
    frame : (N,) int64
        Frame index, ``>= 0``.
    segment : (N,) int64
        Segment (3D line) id, ``>= 0``.
    uv1, uv2 : (N, 2) float64
        The two observed endpoints in pixels, ``(u, v)`` as in :class:`Tracks`.
    """

    frame: np.ndarray
    segment: np.ndarray
    uv1: np.ndarray
    uv2: np.ndarray

    def __post_init__(self):
        frame = _as_ids("frame", self.frame)
        n = frame.shape[0]
        segment = _as_ids("segment", self.segment, n)
        uv1 = _as_uv("uv1", self.uv1, n)
        uv2 = _as_uv("uv2", self.uv2, n)
        _check_unique_pairs(frame, segment, "segment")
        object.__setattr__(self, "frame", frame)
        object.__setattr__(self, "segment", segment)
        object.__setattr__(self, "uv1", uv1)
        object.__setattr__(self, "uv2", uv2)

    def __len__(self) -> int:
        return int(self.frame.shape[0])

    def sorted(self) -> "Segments":
        """The same observations ordered by ``(frame, segment)``."""
        order = np.lexsort((self.segment, self.frame))
        return Segments(self.frame[order], self.segment[order], self.uv1[order], self.uv2[order])


# -- reading ------------------------------------------------------------------------------------------
def _parse_id(text: str, where: str) -> int:
    s = text.strip()
    if _INT_RE.fullmatch(s):
        value = int(s)
        if value < 0:
            raise ValueError(f"{where}: {text!r} is negative, expected an integer >= 0")
        return value
    raise ValueError(f"{where}: {text!r} is not an integer, expected an integer >= 0")


def _parse_float(text: str, where: str) -> float:
    s = text.strip()
    if s.lower() in _NONFINITE:
        raise ValueError(f"{where}: {text!r} is not finite, expected a finite number")
    if not _FLOAT_RE.fullmatch(s):
        raise ValueError(f"{where}: {text!r} is not a number")
    return float(s)


def _check_header(header: list[str], required: tuple[str, ...], allowed: tuple[str, ...],
                  label: str) -> list[str]:
    """Validate a header row and return its stripped column names."""
    names = [h.strip() for h in header]
    want = ",".join(required)
    for k, name in enumerate(required):
        if k >= len(names):
            raise ValueError(f"{label}: missing column {name!r} (header must start with {want!r}, "
                             f"got {','.join(names)!r})")
        if names[k] != name:
            if name in names:
                raise ValueError(f"{label}: column {names.index(name) + 1} is {name!r} but must be "
                                 f"column {k + 1} (header must start with {want!r})")
            raise ValueError(f"{label}: column {k + 1} is named {names[k]!r}, expected {name!r} "
                             f"(header must start with {want!r})")
    extra = names[len(required):]
    for k, name in enumerate(extra, start=len(required) + 1):
        if not name:
            raise ValueError(f"{label}: column {k} has an empty name (a trailing comma?)")
    seen = set(required)
    for k, name in enumerate(extra, start=len(required) + 1):
        if name in seen:
            raise ValueError(f"{label}: column {k} repeats the name {name!r}")
        if name not in allowed:
            extra_ok = f"only {', '.join(allowed)!s} may follow them" if allowed else "no column may follow them"
            raise ValueError(f"{label}: unexpected column {k} {name!r} (the header must be {want!r}; "
                             f"{extra_ok})")
        seen.add(name)
    return names


def _read_table(path, required: tuple[str, ...], n_ids: int, optional_float: tuple[str, ...]):
    """Read a CSV whose first ``n_ids`` required columns are ids and the rest floats.

    Returns ``(ids (N, n_ids) int64, values (N, k) float64, optional {name: (N,) float64})``.
    """
    path = Path(path)
    label = str(path)
    try:
        return _parse_table(path, label, required, n_ids, optional_float)
    except (UnicodeDecodeError, csv.Error) as err:
        raise ValueError(f"{label}: not a readable UTF-8 CSV file ({err})") from None


def _parse_table(path: Path, label: str, required, n_ids: int, optional_float):
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            raise ValueError(f"{label}: the file is empty, expected a header {','.join(required)!r}")
        names = _check_header(header, required, optional_float, label)
        opt_cols = {name: names.index(name) for name in optional_float if name in names}
        ids, values, lines, opts = [], [], [], {name: [] for name in opt_cols}
        n_float = len(required) - n_ids
        for row in reader:
            line = reader.line_num
            if not row or (len(row) == 1 and not row[0].strip()):
                continue
            if len(row) != len(names):
                raise ValueError(f"{label} line {line}: {len(row)} fields, expected {len(names)} "
                                 f"(the header has {len(names)} columns)")
            ids.append([_parse_id(row[k], f"{label} line {line}, column {names[k]!r}")
                        for k in range(n_ids)])
            values.append([_parse_float(row[k], f"{label} line {line}, column {names[k]!r}")
                           for k in range(n_ids, len(required))])
            for name, k in opt_cols.items():
                where = f"{label} line {line}, column {name!r}"
                value = _parse_float(row[k], where)
                if name == "sigma" and value <= 0:
                    raise ValueError(f"{where}: {row[k]!r} must be > 0 (a standard deviation in pixels)")
                opts[name].append(value)
            lines.append(line)
    ids = np.array(ids, dtype=np.int64).reshape(-1, n_ids)
    dup = _first_duplicate(ids[:, 0], ids[:, 1])
    if dup is not None:
        k1, k2 = dup
        raise ValueError(f"{label} lines {lines[k1]} and {lines[k2]}: (frame, {required[1]}) = "
                         f"({ids[k1, 0]}, {ids[k1, 1]}) occurs twice, expected at most one row per pair")
    values = np.array(values, dtype=np.float64).reshape(-1, n_float)
    opts = {name: np.array(v, dtype=np.float64) for name, v in opts.items()}
    return ids, values, opts


def read_tracks(path) -> Tracks:
    """Read a ``tracks.csv`` file.

    Parameters
    ----------
    path : str or Path
        The file, header ``frame,track,u,v`` then optional extra columns (``sigma`` is read).

    Returns
    -------
    Tracks
        Rows in file order. ``sigma`` is set if the file has a ``sigma`` column.

    Raises
    ------
    ValueError
        For any violation of the rules in the module docstring, naming file, line and column.
    """
    ids, values, opts = _read_table(path, TRACK_COLUMNS, 2, ("sigma",))
    try:
        return Tracks(ids[:, 0], ids[:, 1], values, opts.get("sigma"))
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def read_segments(path) -> Segments:
    """Read a ``segments.csv`` file (header ``frame,segment,u1,v1,u2,v2``, extra columns ignored).

    Returns
    -------
    Segments
        Rows in file order.

    Raises
    ------
    ValueError
        For any violation of the rules in the module docstring, naming file, line and column.
    """
    ids, values, _ = _read_table(path, SEGMENT_COLUMNS, 2, ())
    try:
        return Segments(ids[:, 0], ids[:, 1], values[:, 0:2], values[:, 2:4])
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


# -- writing ------------------------------------------------------------------------------------------
def _write_atomic(path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    fd, tmp = temp_beside(path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _format_rows(header: tuple[str, ...], ints: list[np.ndarray], floats: list[np.ndarray]) -> str:
    lines = [",".join(header)]
    int_cols = [a.tolist() for a in ints]
    float_cols = [a.tolist() for a in floats]
    for k in range(len(int_cols[0])):
        lines.append(",".join([str(c[k]) for c in int_cols] + [repr(c[k]) for c in float_cols]))
    return "\n".join(lines) + "\n"


def write_tracks(path, tracks: Tracks) -> None:
    """Write ``tracks`` to ``path`` as ``tracks.csv``, atomically.

    Rows are sorted by ``(frame, track)``; a ``sigma`` column is added when ``tracks.sigma`` is set.
    Floats are written in their shortest exact decimal form, so :func:`read_tracks` returns
    ``tracks.sorted()`` exactly.
    """
    if not isinstance(tracks, Tracks):
        raise ValueError(f"tracks must be a Tracks, got {type(tracks).__name__}")
    t = tracks.sorted()
    header, floats = TRACK_COLUMNS, [t.uv[:, 0], t.uv[:, 1]]
    if t.sigma is not None:
        header, floats = header + ("sigma",), floats + [t.sigma]
    _write_atomic(path, _format_rows(header, [t.frame, t.track], floats))


def write_segments(path, segments: Segments) -> None:
    """Write ``segments`` to ``path`` as ``segments.csv``, atomically, sorted by ``(frame, segment)``."""
    if not isinstance(segments, Segments):
        raise ValueError(f"segments must be a Segments, got {type(segments).__name__}")
    s = segments.sorted()
    floats = [s.uv1[:, 0], s.uv1[:, 1], s.uv2[:, 0], s.uv2[:, 1]]
    _write_atomic(path, _format_rows(SEGMENT_COLUMNS, [s.frame, s.segment], floats))
