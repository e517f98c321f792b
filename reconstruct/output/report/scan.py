"""The scan report: a pure function from a structure-from-motion result to a report folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reconstruct.geometry.align import align_similarity
from reconstruct.output.report import plots
from reconstruct.output.report.calibration import image_size_of
from reconstruct.output.report.contract import (angle_sigmas_deg, angles_array, as_points, parse_history,
                                         parse_observations, parse_segment_observations, require_keys)
from reconstruct.output.report.page import GENERATOR, write_report_dir
from reconstruct.output.report.render3d import render_views, table_height
from reconstruct.output.report.view3d import view3d_html
from reconstruct.output.report.stats import image_rms_px, per_frame_rms_px, rms_mismatch_note, rms_px
from reconstruct.output.report.table import SCAN_ROWS, parameter_rows

#: keys a scan result must have (the rest of scan.json is shown when present).
SCAN_KEYS = ("rms_px", "iterations", "history", "points")


def parse_scan_points(points) -> tuple[np.ndarray, np.ndarray]:
    """``[{"track": int, "xyz": [x, y, z]}, ...]`` -> ``(track (n,) int, xyz (n, 3))``."""
    if not isinstance(points, (list, tuple)):
        raise ValueError(f"scan['points'] must be a list of {{track, xyz}}, got {type(points).__name__}")
    for i, p in enumerate(points):
        if not isinstance(p, dict) or "track" not in p or "xyz" not in p:
            raise ValueError(f"scan['points'][{i}] must be a dict with track and xyz, got {p!r}")
    track = np.array([p["track"] for p in points], dtype=np.int64).reshape(-1)
    xyz = as_points(np.array([p["xyz"] for p in points], float).reshape(-1, 3), "scan['points'] xyz")
    if len(np.unique(track)) != len(track):
        raise ValueError("scan['points'] has repeated track ids")
    return track, xyz


#: RMS 3D distance after the best similarity, as a fraction of the estimate's RMS spread about its
#: centroid, beyond which the true points cannot be the tracks' points. Unrelated point sets align
#: with a scale near 0, leaving about 100 %; the paper's worst case (fig. 9-10: 13.5 units on a
#: sphere of radius 50) leaves 27 %.
UNRELATED_TRUTH = 0.5


def truth_in_estimate_frame(track: np.ndarray, xyz: np.ndarray, truth_points: np.ndarray):
    """True points of the reconstructed tracks moved onto the estimate by the best similarity.

    Returns
    -------
    aligned : (n, 3) or None
        None with fewer than three tracks that have a true point, or when the true points cannot be
        the tracks' (RMS beyond ``UNRELATED_TRUTH`` of the spread: track ids are not indices into
        the truth's points, as with tracks from an image tracker).
    rms : float, RMS 3D distance in the estimate's units (NaN with fewer than three).
    fraction : float, ``rms`` over the estimate's RMS spread.
    """
    known = track < len(truth_points)
    if np.sum(known) < 3:
        return None, float("nan"), float("nan")
    al = align_similarity(truth_points[track[known]], xyz[known])
    est = xyz[known]
    spread = float(np.sqrt(np.mean(np.sum((est - est.mean(0)) ** 2, axis=1))))
    fraction = al.rms / spread if spread > 0 else float("inf")
    return (al.aligned if fraction <= UNRELATED_TRUTH else None), al.rms, fraction


#: where the camera came from when the table plane and the scale are known (scan.json camera_source).
CALIBRATED_SOURCES = ("calib.json", "truth", "given")


@dataclass(frozen=True)
class ScanInputs:
    """The checked inputs of :func:`write_scan_report` (shapes as there)."""

    track: np.ndarray
    xyz: np.ndarray
    history: list
    obs: object
    seg_obs: object
    c: np.ndarray
    angles_deg: np.ndarray | None
    n_frames: int
    sigma_angles: np.ndarray | None
    image_size: tuple | None
    segments: np.ndarray | None
    cameras: np.ndarray | None
    colours: np.ndarray | None
    surface: tuple | None


def parse_surface(surface, colours, n_points: int):
    """``(surface, colours)`` checked: a surface is ``(vertices (v, 3), faces (f, 3) int, vertex
    colours (v, 3) or None)``, colours ``(n_points, 3)`` uint8."""
    if colours is not None:
        colours = np.asarray(colours)
        if colours.shape != (n_points, 3):
            raise ValueError(f"point_colours must have shape ({n_points}, 3), got {colours.shape}")
        colours = np.clip(colours, 0, 255).astype(np.uint8)
    if surface is None:
        return None, colours
    v, f, vc = surface
    v, f = as_points(v, "surface vertices"), np.asarray(f)
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and (f.min() < 0 or f.max() >= len(v))):
        raise ValueError(f"surface faces must be (f, 3) vertex indices, got shape {f.shape}")
    if vc is not None and np.shape(vc) != (len(v), 3):
        raise ValueError(f"surface vertex colours must have shape ({len(v)}, 3), got {np.shape(vc)}")
    return (v, f.astype(np.int64), None if vc is None else np.asarray(vc, np.uint8)), colours


def parse_scan_inputs(scan, observations, segments, camera_centres_in_obj, segment_observations,
                      point_colours, surface) -> ScanInputs:
    """Check every input of the scan report against the contract (docs/reports.md)."""
    require_keys(scan, SCAN_KEYS, "scan")
    track, xyz = parse_scan_points(scan["points"])
    history = parse_history(scan["history"], "scan")
    obs = parse_observations(observations)
    seg_obs = None if segment_observations is None else parse_segment_observations(segment_observations)
    c = np.asarray(scan.get("c", (0.0, 0.0, 0.0)), float)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"scan['c'] must be 3 finite numbers, got {scan.get('c')!r}")
    angles_deg = angles_array(scan["angles_deg"], "scan['angles_deg']") if "angles_deg" in scan \
        else None
    n_frames = int(max(obs.frame.max(initial=-1),
                       -1 if seg_obs is None else seg_obs.frame.max(initial=-1))) + 1
    if angles_deg is not None:
        if n_frames > len(angles_deg):
            raise ValueError(f"the observations' frames go up to {n_frames - 1} but scan['angles_deg'] "
                             f"has {len(angles_deg)} frames")
        n_frames = len(angles_deg)
    sigma_angles = angle_sigmas_deg(scan, n_frames) if angles_deg is not None else None
    image_size = image_size_of(scan, "scan") if scan.get("image_size") is not None else None
    seg = None
    if segments is not None:
        seg = np.asarray(segments, float)
        if seg.ndim != 3 or seg.shape[1:] != (2, 3) or not np.all(np.isfinite(seg)):
            raise ValueError(f"segments must be finite with shape (M, 2, 3), got {seg.shape}")
    cams = None if camera_centres_in_obj is None else as_points(camera_centres_in_obj,
                                                                "camera_centres_in_obj")
    surface, colours = parse_surface(surface, point_colours, len(xyz))
    return ScanInputs(track, xyz, history, obs, seg_obs, c, angles_deg, n_frames, sigma_angles,
                      image_size, seg, cams, colours, surface)


def parse_truth(truth, inp: ScanInputs):
    """``(aligned true points or None, their RMS distance, its fraction of the spread, true angles
    or None)`` of the optional truth dict."""
    aligned, rms, fraction, angles = None, float("nan"), float("nan"), None
    if truth is None:
        return aligned, rms, fraction, angles
    if not isinstance(truth, dict):
        raise ValueError(f"truth must be a dict, got {type(truth).__name__}")
    if "points" in truth:
        aligned, rms, fraction = truth_in_estimate_frame(
            inp.track, inp.xyz, as_points(truth["points"], "truth['points']"))
    if "angles_deg" in truth and inp.angles_deg is not None:
        angles = angles_array(truth["angles_deg"], "truth['angles_deg']")
        if angles.shape != inp.angles_deg.shape:
            raise ValueError(f"truth['angles_deg'] has {angles.size} frames, scan "
                             f"['angles_deg'] {inp.angles_deg.size}")
    return aligned, rms, fraction, angles


def report_head(scan: dict, inp: ScanInputs, truth, truth_rms: float, truth_fraction: float,
                truth_aligned) -> dict:
    """The report description without its figures: status, notes, the parameter table."""
    obs_rms = image_rms_px(inp.obs, inp.seg_obs)
    # the verdict's reasons first (reconstruct.scan.verdict: refusals, then frames without an angle)
    notes = list((scan.get("verdict") or {}).get("reasons", []))
    notes += [n for n in [rms_mismatch_note(scan["rms_px"], obs_rms)] if n]
    if truth is not None and "points" in truth and truth_aligned is None:
        notes.append("Fewer than three reconstructed tracks have a true point; truth not drawn."
                     if np.isnan(truth_rms) else
                     f"The true points do not match the tracks by track id: after the best "
                     f"similarity their RMS distance is {truth_rms:.4g}, {100 * truth_fraction:.0f} % "
                     "of the points' spread; truth not drawn. (Track ids index truth.json's points "
                     "only for the simulator's own tracks.)")
    counts = {"n_points": len(inp.xyz), "n_frames": inp.n_frames,
              **({} if inp.segments is None else {"n_segments": len(inp.segments)})}
    return {"generator": GENERATOR, "kind": "scan", "title": "Turntable scan",
            "status": scan.get("status"), "message": scan.get("message"),
            "usable": scan.get("usable"), "notes": notes,
            "table": parameter_rows(dict(counts, **scan), SCAN_ROWS, truth)}


def length_unit(scan: dict) -> str:
    """The unit of the points: the calibration's length unit, or arbitrary with a guessed camera."""
    return ("calibration units" if scan.get("camera_source") in CALIBRATED_SOURCES
            else "arbitrary units")


def view_entries(tmp: Path, scan: dict, inp: ScanInputs, truth_aligned, truth_rms: float) -> list:
    """The 3D figures: side, top (and cameras) PNGs and the interactive ``view3d.html``."""
    views = {"side": tmp / "scan_side.png", "top": tmp / "scan_top.png"}
    if inp.cameras is not None:
        views["cameras"] = tmp / "scan_cameras.png"
    geometry = inp.xyz if inp.surface is None else np.concatenate([inp.xyz, inp.surface[0]])
    table_z = table_height(inp.c, geometry, scan.get("camera_source") in CALIBRATED_SOURCES)
    unit = length_unit(scan)
    scene = render_views(views, inp.xyz, inp.c, inp.segments, truth_aligned, inp.cameras,
                         point_colours=inp.colours, mesh=inp.surface, table_z=table_z, unit=unit)
    drawn = (["reconstructed points" + (" in their colours" if inp.colours is not None else " (blue)")]
             if len(inp.xyz) else []) + (["the surface"] if inp.surface is not None else []) + (
        ["segments (orange)"] if inp.segments is not None else [])
    disk = ("no turntable disk (without a calibration the table plane's height is unknown)"
            if table_z is None else
            f"the turntable disk (radius {scene['disk_radius']:.4g}, top at z = {table_z:.4g}: the "
            "calibration's table plane, or just under the object where that plane cuts it)")
    legend = (", ".join(drawn or ["nothing reconstructed"])
              + (f", true points after the best similarity alignment (grey; RMS distance "
                 f"{truth_rms:.4g} in the estimate's units)" if truth_aligned is not None else "")
              + f", {disk} and the rotation axis (black); axes in {unit}")
    data3d = {"n_points": len(inp.xyz), "c": inp.c, **scene, "table_z": table_z, "unit": unit,
              "truth_rms": truth_rms}
    entries = [{"id": f"scan_{view}", "file": f"scan_{view}.png", "title": title,
                "caption": f"Orthographic {view} view of {legend} (cf. figures 15–16 of "
                           "Szeliski & Kang).", "data": data3d}
               for view, title in (("side", "Side view"), ("top", "Top view"))]
    if inp.cameras is not None:
        entries.append({"id": "scan_cameras", "file": "scan_cameras.png",
                        "title": "Camera centres", "caption": f"Top view of {legend}, and the "
                        "camera centre of every frame (red) in the object frame.",
                        "data": {"camera_centres_in_obj": inp.cameras}})
    disk3d = None if table_z is None else (scene["disk_centre"], scene["disk_radius"], table_z)
    (tmp / "view3d.html").write_text(view3d_html(inp.xyz, inp.colours, unit, inp.surface, disk3d,
                                                 scene["axis_ends"]), encoding="utf-8")
    entries.append({"id": "scan_view3d", "file": "view3d.html", "title": "3D view (drag to turn)",
                    "caption": f"The same scene to turn, zoom and pan (plotly, offline): {legend}.",
                    "data": {"n_points": len(inp.xyz),
                             "surface_faces": 0 if inp.surface is None else len(inp.surface[1])}})
    return entries


def image_entries(tmp: Path, inp: ScanInputs, truth_angles) -> list:
    """The 2D figures: tracks or segments, convergence, residuals, angles."""
    entries: list = []

    def add(fig_and_data, fig_id, title, caption):
        entries.append(plots.write_figure(tmp, fig_and_data, fig_id, title, caption))

    obs, seg_obs, n_frames = inp.obs, inp.seg_obs, inp.n_frames
    # a segments-only scan has no point observations: no point figures
    with_points = seg_obs is None or obs.frame.size > 0
    if seg_obs is not None:
        frames, counts = np.unique(seg_obs.frame, return_counts=True)
        shown = int(frames[np.argmax(counts)]) if frames.size else 0
        add(plots.segments_figure(seg_obs, shown, inp.image_size), "scan_segments",
            "Observed and reprojected segments",
            f"left: the observed segments of every frame; right: frame {shown} (the frame with "
            "the most segments), observed (blue) and reprojected (red), each reprojected endpoint "
            "joined to its observed endpoint; only the distance across the observed line counts "
            "(eq. 14; cf. figure 12).")
    if with_points:
        add(plots.tracks_figure(obs, inp.image_size), "scan_tracks",
            "Observed and reprojected tracks",
            "left: the observed tracks; middle: the reprojections of the estimate; right: both, "
            "each reprojection joined to its observation (cf. figures 7 and 15c–16c).")
    add(plots.convergence_figure(inp.history), "scan_convergence",
        "Error against iteration",
        "cost, RMS image error (px) and, where the truth is known, the 3D errors against "
        "iteration (cf. figures 9–14); dashed lines start a robust round or solve.")
    if seg_obs is not None:
        add(plots.segment_residuals_figure(seg_obs, n_frames), "scan_segment_residuals",
            "Perpendicular distances of the segments",
            "distance of each reprojected endpoint from its observed line (the paper's image "
            "error for lines, section 8.3), over the endpoint observations in use: RMS per "
            "frame (dashed: all frames) and histogram with the normal density of the same RMS.")
    if with_points:
        point_rms = rms_px(obs.residual_px[obs.used])
        rms, count = per_frame_rms_px(obs, n_frames)
        add(plots.per_frame_rms_figure(rms, count, point_rms), "scan_frame_rms",
            "RMS residual per frame",
            f"sqrt(mean |predicted − observed|²) over the point observations in use of each "
            f"frame; dashed: all frames ({point_rms:.4g} px).")
        add(plots.residual_histogram_figure(obs), "scan_residual_histogram",
            "Residual histogram",
            "u and v components of the residuals in use, with the normal density of the same RMS.")
        if inp.image_size is not None:
            add(plots.residual_vectors_figure(obs, inp.image_size),
                "scan_residual_vectors", "Residual vectors over the image",
                "predicted − observed at each observation, magnified (factor in the title).")
    if inp.angles_deg is not None:
        add(plots.angles_figure(inp.angles_deg, truth_angles, inp.sigma_angles), "scan_angles",
            "Turntable angles", "recovered turntable angle per frame" + (
                "; right: recovered − true after removing the common offset."
                if truth_angles is not None else "."))
    return entries


def write_scan_report(out_dir, scan: dict, observations, segments=None, camera_centres_in_obj=None,
                      truth: dict | None = None, segment_observations=None, point_colours=None,
                      surface=None) -> Path:
    """Write ``report.html``, ``report.json``, the PNGs and ``view3d.html`` of a scan into ``out_dir``.

    Parameters
    ----------
    out_dir : path of the report folder; created, or replaced if it holds an earlier report.
    scan : the ``scan.json`` dict (keys in docs/reports.md; at least ``SCAN_KEYS``); points in the
        object frame, ``c`` (3,) the object-frame point on the rotation axis (origin if absent).
    observations : mapping of ``frame (N,)``, ``point (N,)`` (= track id), ``uv_observed (N, 2)``,
        ``uv_predicted (N, 2)``, ``rejected (N,)``.
    segments : (M, 2, 3) reconstructed segment endpoints in the object frame, optional.
    camera_centres_in_obj : (n_frames, 3) camera centre of each frame in the object frame, optional.
    truth : dict with ``points`` (n_true, 3) indexed by track id and optionally ``angles_deg``.
    segment_observations : mapping of ``frame (M,)``, ``segment (M,)``, ``observed (M, 2, 2)``,
        ``predicted (M, 2, 2)``, ``rejected (M, 2)``: the observed line segments and their
        reprojections, optional (``observations`` then holds the point tracks only, possibly none).
    point_colours : (n_points, 3) uint8 RGB of ``scan['points']``, optional.
    surface : ``(vertices (v, 3), faces (f, 3), vertex colours (v, 3) or None)``, optional.

    Returns
    -------
    Path of ``report.html``.

    Raises
    ------
    ValueError
        The inputs break the contract, or ``out_dir`` exists and is not a report folder.
    """
    inp = parse_scan_inputs(scan, observations, segments, camera_centres_in_obj,
                            segment_observations, point_colours, surface)
    truth_aligned, truth_rms, truth_fraction, truth_angles = parse_truth(truth, inp)
    report = report_head(scan, inp, truth, truth_rms, truth_fraction, truth_aligned)

    def build(tmp: Path) -> list:
        return (view_entries(tmp, scan, inp, truth_aligned, truth_rms)
                + image_entries(tmp, inp, truth_angles))

    return write_report_dir(out_dir, report, build)
