"""Matplotlib figures of a result (Agg canvas, no pyplot state).

Each ``*_figure`` function takes plain arrays and returns ``(Figure, data)``: the figure and the
numbers it draws, which go into ``report.json`` beside the picture.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from reconstruct.output.report.contract import Observations, SegmentObservations, history_breaks, history_traces
from reconstruct.output.report.stats import angle_errors_deg, arrow_scale, frame_rms, rms_px

DPI = 100


def new_figure(width_in: float, height_in: float) -> Figure:
    """A figure on its own Agg canvas."""
    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_png(fig: Figure, path) -> None:
    """Write ``fig`` as a PNG to ``path``."""
    fig.savefig(path, format="png", dpi=DPI)


def write_figure(directory, fig_and_data, fig_id: str, title: str, caption: str) -> dict:
    """Save a ``(Figure, data)`` pair as ``<fig_id>.png`` in ``directory``; return its report entry
    ``{id, file, title, caption, data}``."""
    fig, data = fig_and_data
    name = f"{fig_id}.png"
    save_png(fig, Path(directory) / name)
    return {"id": fig_id, "file": name, "title": title, "caption": caption, "data": data}


def image_extent(image_size) -> tuple[float, float, float, float]:
    """``imshow`` extent putting pixel ``(row i, col j)`` centred at ``(u, v) = (j, i)``
    (docs/conventions.md): ``(-0.5, W - 0.5, H - 0.5, -0.5)``."""
    W, H = image_size
    return (-0.5, W - 0.5, H - 0.5, -0.5)


def _image_axes(ax, image_size) -> None:
    left, right, bottom, top = image_extent(image_size)
    ax.set_xlim(left, right)
    ax.set_ylim(bottom, top)
    ax.set_aspect("equal")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")


def _log_scale_fits(y: np.ndarray) -> bool:
    """Positive values spanning more than a factor 30 read better on a log axis."""
    y = y[np.isfinite(y)]
    return y.size > 1 and np.all(y > 0) and y.max() / y.min() > 30


#: history traces whose names start with one of these are 3D errors and share one panel.
ERROR_PREFIXES = ("error", "err3d")


def convergence_figure(history: list[dict], group_prefixes=ERROR_PREFIXES) -> tuple[Figure, dict]:
    """Every numeric trace of a history against iteration, one panel each (the paper's figures 6a
    and 9-14); traces whose name starts with one of ``group_prefixes`` share one panel. Dashed lines
    mark the start of each robust round or solve."""
    traces = history_traces(history)
    it = traces.pop("iteration")
    grouped = {k: v for k, v in traces.items() if k.startswith(tuple(group_prefixes))}
    panels = [[k] for k in traces if k not in grouped]
    if grouped:
        panels.insert(min(2, len(panels)), list(grouped))
    n_cols = 2 if len(panels) > 1 else 1
    n_rows = max(1, -(-len(panels) // n_cols))
    fig = new_figure(10, 2.6 * n_rows + 0.4)
    axes = fig.subplots(n_rows, n_cols, squeeze=False).ravel()
    breaks = history_breaks(history)
    for ax, names in zip(axes, panels):
        for name in names:
            ax.plot(it, traces[name], marker="o", ms=3, label=name)
        if all(_log_scale_fits(traces[n]) for n in names):
            ax.set_yscale("log")
        else:
            ax.ticklabel_format(axis="y", useOffset=False)  # show 117.93, not 0.03 + 1.179e2
        for it_break in breaks:
            ax.axvline(it_break, color="0.5", ls="--", lw=0.8)
        ax.set_xlabel("iteration")
        ax.set_title(", ".join(names), fontsize=10)
        if len(names) > 1:
            ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    if not panels:
        axes[0].set_visible(True)
        axes[0].text(0.5, 0.5, "empty history", ha="center", va="center")
    data = {"iteration": it, **traces, "solve_starts": breaks}
    return fig, data


def per_frame_rms_figure(rms: np.ndarray, count: np.ndarray, overall_rms_px: float) -> tuple[Figure, dict]:
    """Bar chart of the RMS residual of each frame; frames without used observations marked."""
    fig = new_figure(10, 3.2)
    ax = fig.subplots()
    frames = np.arange(len(rms))
    ok = np.isfinite(rms)
    ax.bar(frames[ok], rms[ok], color="tab:blue", width=0.8)
    if np.any(~ok):
        ax.plot(frames[~ok], np.zeros(np.sum(~ok)), "rx", label="no observations used")
    if np.isfinite(overall_rms_px):
        ax.axhline(overall_rms_px, color="k", ls="--", lw=0.8, label="all frames")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    ax.set_xlabel("frame")
    ax.set_ylabel("RMS residual [px]")
    ax.grid(alpha=0.3, axis="y")
    return fig, {"frame": frames, "rms_px": rms, "count": count, "overall_rms_px": overall_rms_px}


def residual_vectors_figure(obs: Observations, image_size) -> tuple[Figure, dict]:
    """Residual vectors ``uv_predicted - uv_observed`` drawn at the observations over the image,
    magnified and coloured by length; rejected observations as red crosses (as mrcal shows them)."""
    W, H = image_size
    fig = new_figure(10, 10 * H / W * 0.9 + 0.6)
    ax = fig.subplots()
    used = obs.used
    e = obs.residual_px[used]
    uv = obs.uv_observed[used]
    scale = arrow_scale(e, W)
    length = np.linalg.norm(e, axis=1)
    if len(e):
        q = ax.quiver(uv[:, 0], uv[:, 1], e[:, 0], e[:, 1], length, angles="xy", scale_units="xy",
                      scale=1.0 / scale, cmap="viridis", width=0.002)
        fig.colorbar(q, ax=ax, label="|residual| [px]", shrink=0.8)
    rej = obs.rejected
    if np.any(rej):
        ax.plot(obs.uv_observed[rej, 0], obs.uv_observed[rej, 1], "rx", ms=5, label="rejected")
        ax.legend(fontsize=8, loc="upper right")
    _image_axes(ax, image_size)
    ax.set_title(f"residuals, arrows magnified ×{scale:g}", fontsize=10)
    return fig, {"arrow_scale": scale, "n_used": int(np.sum(used)), "n_rejected": int(np.sum(rej))}


def residual_histogram_figure(obs: Observations) -> tuple[Figure, dict]:
    """Histograms of the u and v residual components with the normal density of the same RMS."""
    e = obs.residual_px[obs.used]
    fig = new_figure(10, 3.4)
    axes = fig.subplots(1, 2)
    data = {}
    for ax, k, name in zip(axes, (0, 1), ("u", "v")):
        data[f"rms_{name}_px"], hist = _normal_histogram(ax, e[:, k], "residuals")
        ax.set_xlabel(f"{name} residual [px]")
        if hist is not None:
            data[f"hist_{name}"] = hist
    return fig, data


def _normal_histogram(ax, values: np.ndarray, label: str) -> tuple[float, dict | None]:
    """Density histogram of ``values (K,)`` with the normal density of the same RMS drawn over it.

    Returns
    -------
    (rms, {"density", "edges"}), or (NaN, None) without values.
    """
    ax.set_ylabel("density")
    if len(values) == 0:
        ax.text(0.5, 0.5, "no residuals", ha="center", va="center", transform=ax.transAxes)
        return float("nan"), None
    sigma = float(np.sqrt(np.mean(values ** 2)))
    counts, edges, _ = ax.hist(values, bins=min(60, max(10, len(values) // 20)), density=True,
                               color="tab:blue", alpha=0.7, label=label)
    if sigma > 0:
        x = np.linspace(edges[0], edges[-1], 200)
        ax.plot(x, np.exp(-0.5 * (x / sigma) ** 2) / (sigma * np.sqrt(2 * np.pi)), "k-",
                lw=1, label=f"N(0, {sigma:.3g}²)")
    ax.legend(fontsize=8)
    return sigma, {"density": counts, "edges": edges}


def angles_figure(angles_deg: np.ndarray, truth_deg: np.ndarray | None,
                  sigma_deg: np.ndarray | None = None) -> tuple[Figure, dict]:
    """Recovered turntable angles against frame index, with the truth and the gauge-free error
    (the paper's figure 6b) where the truth is given; ``sigma_deg`` (n,) standard deviations, NaN
    where unknown, draw ±1 sigma bars on the error."""
    frames = np.arange(len(angles_deg))
    has_truth = truth_deg is not None
    fig = new_figure(10, 3.4)
    axes = fig.subplots(1, 2 if has_truth else 1, squeeze=False).ravel()
    ok = np.isfinite(angles_deg)
    axes[0].plot(frames[ok], angles_deg[ok], "o-", ms=3, label="recovered")
    data = {"frame": frames, "angles_deg": angles_deg}
    if has_truth:
        err = angle_errors_deg(angles_deg, truth_deg)
        axes[0].plot(frames, truth_deg, "k--", lw=1, label="truth")
        if sigma_deg is not None:
            axes[1].errorbar(frames, err["error_deg"], yerr=np.nan_to_num(sigma_deg), fmt="o-", ms=3,
                             capsize=2, label="±1 standard deviation")
            axes[1].legend(fontsize=8)
            data["sigma_deg"] = sigma_deg
        else:
            axes[1].plot(frames, err["error_deg"], "o-", ms=3)
        axes[1].axhline(0, color="k", lw=0.8)
        axes[1].set_xlabel("frame")
        axes[1].set_ylabel("error [deg]")
        axes[1].set_title(f"recovered − truth (common offset {err['offset_deg']:.3g}° removed)\n"
                          f"RMS {err['rms_deg']:.3g}°", fontsize=9)  # two lines: one is cut off
        axes[1].grid(alpha=0.3)
        data.update(truth_deg=truth_deg, **err)
    if np.any(~ok):
        axes[0].plot(frames[~ok], np.zeros(np.sum(~ok)), "rx", label="skipped")
    axes[0].set_xlabel("frame")
    axes[0].set_ylabel("angle [deg]")
    axes[0].legend(fontsize=8)
    axes[0].grid(alpha=0.3)
    return fig, data


def frame_overlay_figure(image: np.ndarray, obs: Observations, frame: int) -> tuple[Figure, dict]:
    """One image with its detections (circles), their reprojections (+) and the join lines.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) RGB uint8 image.
    """
    H, W = image.shape[:2]
    fig = new_figure(10, 8)
    ax = fig.subplots()
    ax.imshow(image, cmap="gray" if image.ndim == 2 else None, extent=image_extent((W, H)),
              interpolation="nearest")
    sel = obs.frame == frame
    used = sel & obs.used
    rej = sel & obs.rejected
    obs_uv, pred_uv = obs.uv_observed, obs.uv_predicted
    ax.add_collection(LineCollection(np.stack([obs_uv[used], pred_uv[used]], axis=1),
                                     colors="yellow", linewidths=1))
    ax.plot(obs_uv[sel & ~rej, 0], obs_uv[sel & ~rej, 1], "o", mfc="none", mec="lime", ms=7,
            label="detected")
    ax.plot(pred_uv[used, 0], pred_uv[used, 1], "+", color="red", ms=7, label="reprojected")
    if np.any(rej):  # where they were detected, joined to where the estimate puts them
        ax.add_collection(LineCollection(np.stack([obs_uv[rej], pred_uv[rej]], axis=1),
                                         colors="magenta", linewidths=1))
        ax.plot(obs_uv[rej, 0], obs_uv[rej, 1], "x", color="magenta", ms=7, label="rejected")
    _image_axes(ax, (W, H))
    if np.any(sel):  # zoom onto the detections, 10 % margin, within the image
        lo, hi = obs_uv[sel].min(0), obs_uv[sel].max(0)
        pad = 0.1 * max(hi - lo) + 10.0
        ax.set_xlim(max(lo[0] - pad, -0.5), min(hi[0] + pad, W - 0.5))
        ax.set_ylim(min(hi[1] + pad, H - 0.5), max(lo[1] - pad, -0.5))
    ax.legend(fontsize=8, loc="upper right")
    rms = rms_px(obs.residual_px[used])
    ax.set_title(f"frame {frame}: {int(np.sum(sel))} detections, RMS {rms:.3g} px", fontsize=10)
    return fig, {"frame": frame, "n_detections": int(np.sum(sel)), "rms_px": rms}


def _track_lines(obs: Observations, uv: np.ndarray, mask: np.ndarray) -> list[np.ndarray]:
    """One polyline per track through its observations in frame order."""
    idx = np.flatnonzero(mask)
    idx = idx[np.lexsort((obs.frame[idx], obs.point[idx]))]
    tracks = obs.point[idx]
    cuts = np.flatnonzero(np.diff(tracks)) + 1
    return [uv[part] for part in np.split(idx, cuts) if len(part) > 1]


def tracks_figure(obs: Observations, image_size=None) -> tuple[Figure, dict]:
    """Observed tracks, reprojected tracks, and both with the lines joining each reprojection to its
    observation (the paper's figures 7 and 15c-16c), zoomed onto the tracks; ``image_size`` (W, H)
    clips the view to the image when given."""
    fig = new_figure(15, 5.4)
    axes = fig.subplots(1, 3, sharex=True, sharey=True)
    ok = obs.used
    observed = _track_lines(obs, obs.uv_observed, ok)
    predicted = _track_lines(obs, obs.uv_predicted, ok)
    axes[0].add_collection(LineCollection(observed, colors="tab:blue", linewidths=0.6))
    axes[1].add_collection(LineCollection(predicted, colors="tab:red", linewidths=0.6))
    axes[2].add_collection(LineCollection(observed, colors="tab:blue", linewidths=0.4))
    axes[2].add_collection(LineCollection(predicted, colors="tab:red", linewidths=0.4))
    axes[2].add_collection(LineCollection(np.stack([obs.uv_observed[ok], obs.uv_predicted[ok]], 1),
                                          colors="k", linewidths=0.6))
    for ax, title in zip(axes, ("observed tracks", "reprojected tracks",
                                "observed (blue), reprojected (red), joined")):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("u [px]")
    axes[0].set_ylabel("v [px]")
    # zoom onto the tracks (3 % margin), clipped to the image where its size is known
    _zoom_onto(axes[0], np.concatenate([obs.uv_observed, obs.uv_predicted[ok]]), image_size, 0.03)
    for ax in axes:
        ax.set_aspect("equal")
    n_tracks = int(np.unique(obs.point[ok]).size)
    return fig, {"n_tracks": n_tracks, "n_observations_used": int(np.sum(ok))}


def _zoom_onto(ax, uv: np.ndarray, image_size=None, margin: float = 0.05) -> None:
    """Limit ``ax`` to the pixels ``uv (n, 2)`` with a margin, within the image when its size is known
    (v down, as in the image)."""
    if len(uv) == 0:
        return
    pad = margin * max(float(np.max(np.ptp(uv, axis=0))), 1.0)
    lo, hi = uv.min(0) - pad, uv.max(0) + pad
    if image_size is not None:
        lo = np.maximum(lo, -0.5)
        hi = np.minimum(hi, np.asarray(image_size, float) - 0.5)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(hi[1], lo[1])
    ax.set_aspect("equal")


def segments_figure(seg: SegmentObservations, frame: int, image_size=None) -> tuple[Figure, dict]:
    """Observed and reprojected line segments (the paper's figure 12): left, every frame's observed
    segments; right, one frame's observed (blue) and reprojected (red) segments with each reprojected
    endpoint joined to its observed endpoint (black; the slide along the line is nearly free, the
    distance across it is the error)."""
    fig = new_figure(14, 6)
    axes = fig.subplots(1, 2)
    axes[0].add_collection(LineCollection(seg.observed, colors="tab:blue", linewidths=0.6))
    sel = seg.frame == frame
    ok = np.all(np.isfinite(seg.predicted), axis=(1, 2)) & sel
    axes[1].add_collection(LineCollection(seg.observed[sel], colors="tab:blue", linewidths=1.5,
                                          label="observed"))
    axes[1].add_collection(LineCollection(seg.predicted[ok], colors="tab:red", linewidths=1.0,
                                          label="reprojected"))
    joins = np.stack([seg.observed[ok].reshape(-1, 2), seg.predicted[ok].reshape(-1, 2)], axis=1)
    axes[1].add_collection(LineCollection(joins, colors="k", linewidths=0.5))
    rej = seg.rejected[sel]
    if np.any(rej):
        e = seg.observed[sel][rej]
        axes[1].plot(e[:, 0], e[:, 1], "x", color="magenta", ms=7, label="rejected endpoint")
    _zoom_onto(axes[0], seg.observed.reshape(-1, 2), image_size)
    _zoom_onto(axes[1], np.concatenate([seg.observed[sel].reshape(-1, 2),
                                        seg.predicted[ok].reshape(-1, 2)]), image_size)
    perp = seg.perpendicular_px[sel][seg.used[sel]]
    rms = float(np.sqrt(np.mean(perp ** 2))) if perp.size else float("nan")
    axes[0].set_title(f"observed segments, {np.unique(seg.frame).size} frames", fontsize=10)
    axes[1].set_title(f"frame {frame}: {int(np.sum(sel))} segments, perpendicular RMS {rms:.3g} px",
                      fontsize=10)
    axes[1].legend(fontsize=8, loc="upper right")
    for ax in axes:
        ax.set_xlabel("u [px]")
    axes[0].set_ylabel("v [px]")
    return fig, {"frame": frame, "n_segments": int(np.sum(sel)), "perp_rms_px": rms}


def segment_residuals_figure(seg: SegmentObservations, n_frames: int) -> tuple[Figure, dict]:
    """Perpendicular distances of the reprojected endpoints from their observed lines: RMS per frame
    (left) and their histogram with the normal density of the same RMS (right)."""
    used = seg.used
    d = seg.perpendicular_px[used]
    rms, count = frame_rms(np.repeat(seg.frame[:, None], 2, axis=1)[used], d ** 2, n_frames)
    fig = new_figure(10, 3.4)
    axes = fig.subplots(1, 2)
    frames = np.arange(n_frames)
    ok = np.isfinite(rms)
    axes[0].bar(frames[ok], rms[ok], color="tab:blue", width=0.8)
    overall, hist = _normal_histogram(axes[1], d, "endpoints")
    if np.isfinite(overall):
        axes[0].axhline(overall, color="k", ls="--", lw=0.8, label="all frames")
        axes[0].legend(fontsize=8)
    axes[0].set(xlabel="frame", ylabel="RMS perpendicular distance [px]")
    axes[0].grid(alpha=0.3, axis="y")
    axes[1].set_xlabel("signed perpendicular distance [px]")
    return fig, {"frame": frames, "rms_px": rms, "count": count, "overall_rms_px": overall,
                 "hist": hist}
