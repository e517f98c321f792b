"""Points and line segments as one PLY with an edge element."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reconstruct.output.export import write_all


def ply_line_set(points_xyz=None, segments_xyz=None) -> str:
    """Points and segments as one ASCII PLY: vertices (the points, then both endpoints of every
    segment) and an ``edge`` element ``vertex1 vertex2`` per segment (the PLY line set that
    MeshLab, CloudCompare and Open3D read; trimesh reads the vertices).

    Parameters
    ----------
    points_xyz : (n, 3) or None.
    segments_xyz : (S, 2, 3) or None.

    Returns
    -------
    str, the file's text.
    """
    P = np.zeros((0, 3)) if points_xyz is None else np.asarray(points_xyz, float).reshape(-1, 3)
    S = np.zeros((0, 2, 3)) if segments_xyz is None else np.asarray(segments_xyz, float)
    if S.ndim != 3 or S.shape[1:] != (2, 3):
        raise ValueError(f"segments_xyz must have shape (S, 2, 3), got {S.shape}")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(S))):
        raise ValueError("points_xyz and segments_xyz must be finite")
    V = np.vstack([P, S.reshape(-1, 3)])
    edges = len(P) + np.arange(2 * len(S)).reshape(-1, 2)
    lines = ["ply", "format ascii 1.0", f"element vertex {len(V)}", "property float x",
             "property float y", "property float z", f"element edge {len(edges)}",
             "property int vertex1", "property int vertex2", "end_header"]
    lines += [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in V]
    lines += [f"{a} {b}" for a, b in edges]
    return "\n".join(lines) + "\n"


def write_ply_lines(path, points_xyz=None, segments_xyz=None) -> None:
    """Write :func:`ply_line_set` to ``path`` atomically (the exports' :func:`write_all`)."""
    path = Path(path)
    write_all(path.parent, {path.name: ply_line_set(points_xyz, segments_xyz)})
