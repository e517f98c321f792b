"""The scan report's 3D view one can turn: a self-contained HTML page (plotly, its JavaScript
inlined, so it works offline) with the coloured points, the surface mesh, the turntable disk at
the table plane and the rotation axis, axes titled with the length unit.

plotly draws ``scatter3d`` / ``mesh3d`` with WebGL; a browser without it shows plotly's own notice.
"""

from __future__ import annotations

import numpy as np

#: figure height in pixels inside the report's frame.
HEIGHT_PX = 640


def _rgb(colours: np.ndarray) -> list[str]:
    return [f"rgb({r},{g},{b})" for r, g, b in np.asarray(colours, int)]


def disk_outline(centre: np.ndarray, radius: float, z: float, n: int = 97) -> np.ndarray:
    """``(n, 3)`` closed circle of the turntable's rim in the plane ``z`` (object frame)."""
    phi = np.linspace(0.0, 2 * np.pi, n)
    return np.column_stack([centre[0] + radius * np.cos(phi), centre[1] + radius * np.sin(phi),
                            np.full(n, z)])


def view3d_html(points: np.ndarray, colours: np.ndarray | None, unit: str,
                mesh=None, disk=None, axis_ends: np.ndarray | None = None) -> str:
    """The page.

    Parameters
    ----------
    points : (n, 3) object frame.
    colours : (n, 3) uint8 RGB or None (blue).
    unit : length unit of the axes' titles.
    mesh : ``(vertices (v, 3), faces (f, 3), vertex colours (v, 3) uint8 or None)`` or None.
    disk : ``(centre (3,), radius, z)`` of the turntable disk, or None to leave it out.
    axis_ends : (2, 3) ends of the rotation axis, or None.
    """
    import plotly.graph_objects as go

    traces = []
    if mesh is not None:
        v, f, vc = mesh
        traces.append(go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2],
                                vertexcolor=None if vc is None else _rgb(vc), color="lightgray",
                                opacity=1.0, name="surface", flatshading=False, hoverinfo="skip"))
    if len(points):
        traces.append(go.Scatter3d(x=points[:, 0], y=points[:, 1], z=points[:, 2], mode="markers",
                                   name="points", marker=dict(size=3, color="royalblue" if colours is None
                                                              else _rgb(colours))))
    if disk is not None:
        centre, radius, z = disk
        rim = disk_outline(np.asarray(centre, float), float(radius), float(z))
        traces.append(go.Scatter3d(x=rim[:, 0], y=rim[:, 1], z=rim[:, 2], mode="lines",
                                   name="turntable", line=dict(color="tan", width=6)))
    if axis_ends is not None:
        traces.append(go.Scatter3d(x=axis_ends[:, 0], y=axis_ends[:, 1], z=axis_ends[:, 2],
                                   mode="lines", name="rotation axis", line=dict(color="black", width=4)))
    fig = go.Figure(traces)
    fig.update_layout(height=HEIGHT_PX, margin=dict(l=0, r=0, t=0, b=0), showlegend=True,
                      scene=dict(aspectmode="data", xaxis_title=f"x ({unit})",
                                 yaxis_title=f"y ({unit})", zaxis_title=f"z ({unit})"))
    return fig.to_html(include_plotlyjs=True, full_html=True, config={"displaylogo": False})
