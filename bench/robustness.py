"""Reliability sweeps (issue 9): the convergence envelope and the outlier tables.

Three workflows, each on seeded random simulated scenes (no images: the simulator's tracks, or for
the calibration its exact dot centroids plus Gaussian noise):

* ``calibration``: ``calib.calibrate`` on a 7x7 dot grid turning on the table;
* ``turntable``: ``reconstruct.scan.sfm.reconstruct`` in turntable mode, camera known;
* ``free``: the same in free-motion mode (a pose per frame), camera intrinsics known.

Each scene draws the field of view (5-60 deg across the 640 px width), the camera tilt (10-80 deg
above the table), the distance (the target filling 25-90 % of the width), the total rotation (up to
360 deg), the number of frames, the noise (0-1 px) and the dropout rate (0-30 %).

A run **succeeds** when its error is within 3x the Cramér-Rao prediction:

* scans: the 3D RMS after the best similarity against the truth, predicted from the Fisher
  information at the truth (the model, observations and gauge masks of the solve, evaluated at the
  true points and motion) with the similarity directions projected out;
* calibration: each of ``f``, tilt and distance within 3x its standard deviation from the
  covariance at the solution.

A floor of 1e-5 (relative to the scene size, or of f and distance; 1e-4 deg for the tilt) covers
the solver tolerances at zero noise. Every other outcome is classified: ``refused`` (the result says
it is not usable: an honest failure), ``wrong`` (usable but outside 3x: a confident wrong answer),
``reversed`` (wrong, and right after allowing a mirror image: a depth reversal that was not fixed),
``exception`` (a bug). Draws the simulator cannot render (target out of view) are redrawn.

Usage::

    python bench/robustness.py envelope --scenes 200 --budget-s 2700 --json /tmp/envelope.json
    python bench/robustness.py envelope --inside --seed 10 --scenes 200 --json /tmp/inside.json
    python bench/robustness.py outliers --seeds 5 --json /tmp/outliers.json
    python bench/robustness.py report --envelope /tmp/envelope.json --outliers /tmp/outliers.json
    python bench/robustness.py bounds --draws 300

``report`` prints the markdown tables of docs/reliability.md and draws
docs/images/reliability_envelope.png and docs/images/reliability_outliers.png; ``bounds`` prints the
sphere test's Cramér-Rao bounds beside DESIGN.md's table and the scatter of the estimate over draws.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from calib.calibrate import CalibrationOptions, GridObservations, calibrate  # noqa: E402
from calib.grid import track_grid  # noqa: E402
from calib.target import DotGrid  # noqa: E402
from reconstruct.engine import SolveOptions, solve  # noqa: E402
from reconstruct.features.tracks import Tracks  # noqa: E402
from reconstruct.geometry.align import align_similarity  # noqa: E402
from reconstruct.geometry.model import TurntableModel, dense_jacobian  # noqa: E402
from reconstruct.geometry.problem import Params  # noqa: E402
from reconstruct.geometry.rig import Camera  # noqa: E402
from reconstruct.geometry.rotations import quat_from_rotvec  # noqa: E402
from reconstruct.geometry.uncertainty import rms_bound_after_similarity  # noqa: E402
from reconstruct.scan.depth import ambiguous  # noqa: E402
from reconstruct.scan.options import SfmOptions  # noqa: E402
from reconstruct.scan.sfm import reconstruct  # noqa: E402
from reconstruct.scan.verdict import assess_points  # noqa: E402
from turntable_sim.presets import simulate  # noqa: E402

WORKFLOWS = ("calibration", "turntable", "free")
WIDTH, HEIGHT = 640, 480
TARGET = DotGrid(7, 7, 19.0, 9.5)
GRID_EXTENT_MM = 6 * 19.0 + 9.5          # outer dot edges of the 7x7 grid
SPHERE_SIZE = 100.0
SPHERE_POINTS = 60                        # fewer than the paper's 96: the sweep runs many scenes
#: solver-tolerance floor at zero noise, relative (see the module docstring)
FLOOR_REL, FLOOR_TILT_DEG = 1e-5, 1e-4


# -- scene draws ----------------------------------------------------------------------------------------

def draw_scene(rng: np.random.Generator, workflow: str) -> dict:
    """One random scene: field of view, tilt, distance, rotation, frames, noise, dropout."""
    fov_deg = rng.uniform(5.0, 60.0)
    f_px = 0.5 * WIDTH / np.tan(np.radians(fov_deg) / 2)
    fill = rng.uniform(0.25, 0.9)
    extent = GRID_EXTENT_MM if workflow == "calibration" else SPHERE_SIZE
    distance = max(extent / (fill * 2 * np.tan(np.radians(fov_deg) / 2)), 2.0 * extent)
    frames = int(rng.integers(3 if workflow == "calibration" else 4, 25))
    total_deg = rng.uniform(2.0, 360.0)
    return {"workflow": workflow, "fov_deg": fov_deg, "f_px": f_px, "fill": fill,
            "tilt_deg": 90.0 + rng.uniform(10.0, 80.0), "distance": distance, "frames": frames,
            "total_deg": total_deg, "step_deg": total_deg / frames, "noise_px": rng.uniform(0.0, 1.0),
            "dropout": rng.uniform(0.0, 0.3)}


def rig_overrides(scene: dict) -> dict:
    return dict(frames=scene["frames"], step_deg=scene["step_deg"], f_px=scene["f_px"],
                image_size=(WIDTH, HEIGHT), tilt_deg=scene["tilt_deg"], distance=scene["distance"])


# -- the Cramér-Rao prediction of a scan ------------------------------------------------------------------

def truth_params(res, truth: dict) -> Params:
    """The solve's parametrisation at the truth: true points (by track id), the true turntable
    angles (free motion: ``q_j = Rz(theta_j)``, ``t_j = 0``), the solve's (known) globals with the
    true ``c``."""
    m = res.model
    theta = np.radians(np.asarray(truth["angles_deg"], float)[res.frame_ids])
    frames = res.params.frames.copy()
    if m.motion == "turntable":
        frames[:, 0] = theta
    else:
        frames[:, :4] = quat_from_rotvec(np.outer(theta, [0.0, 0.0, 1.0]))
        frames[:, 4:] = 0.0
    points = np.asarray(truth["points"], float)[res.track_ids]
    params = Params(points, frames, res.params.globals_.copy())
    return m.with_value(params, "c", np.asarray(truth["c"], float))


def predicted_rms(res, truth: dict, noise_px: float) -> float:
    """Cramér-Rao prediction of the 3D RMS after the best similarity (first order): the library's
    :func:`~reconstruct.geometry.uncertainty.rms_bound_after_similarity` of the solve's model at
    the truth."""
    return rms_bound_after_similarity(res.model, truth_params(res, truth), noise_px)


# -- runs -------------------------------------------------------------------------------------------------

def scan_case(scene: dict, seed: int, outliers: float = 0.0):
    """The simulated sphere scan of ``scene``: ``(tracks, camera (the truth), sim)``."""
    sim = simulate("object", "szeliski93-sphere", tracks_only=True, seed=seed, size=SPHERE_SIZE,
                   points=SPHERE_POINTS, visibility="normal", noise=scene["noise_px"],
                   dropout=scene["dropout"], outliers=outliers, **rig_overrides(scene))
    return (*tracks_and_camera(sim), sim)


def tracks_and_camera(sim):
    """The simulator's tracks as :class:`Tracks` and its true camera as a :class:`Camera`."""
    T, t = sim.truth, sim.tracks
    tracks = Tracks(t[:, 0].astype(np.int64), t[:, 1].astype(np.int64), t[:, 2:4])
    K = np.array(T["K"])
    camera = Camera(K[0, 0], (K[0, 2], K[1, 2]), tuple(T["q_cam_table"]), tuple(T["t"]),
                    image_size=tuple(T["image_size"]), source="truth")
    return tracks, camera


def sphere_bound(mode: str, step_deg: float, noise_px: float, frames: int = 8, seed: int = 0) -> float:
    """The Cramér-Rao bound on the 3D RMS after similarity of DESIGN.md's sphere test (the
    ``szeliski93-sphere`` preset: 96 points on a sphere of diameter 100, every point in every
    frame, camera known), ``mode`` "turntable" or "free", for Gaussian noise ``noise_px``: the
    model of a zero-noise solve (its observations, masks and gauge) at the truth."""
    sim = simulate("object", "szeliski93-sphere", tracks_only=True, seed=seed, noise=0.0, step_deg=step_deg,
                   frames=frames)
    tracks, camera = tracks_and_camera(sim)
    res = reconstruct(tracks, camera, SfmOptions(mode=mode, reject_sigma=None, sigma_px=max(noise_px, 0.05)))
    return predicted_rms(res, sim.truth, noise_px)


def scan_options(scene: dict, mode: str, reject: bool = True, loss: str = "none") -> SfmOptions:
    """The options of a sweep's scan: the scene's noise as the stated sigma (floored at 0.05 px)."""
    return SfmOptions(mode=mode, sigma_px=max(scene["noise_px"], 0.05),
                      reject_sigma=3.0 if reject else None, loss=loss)


def run_scan(scene: dict, seed: int, mode: str, outliers: float = 0.0, reject: bool = True,
             loss: str = "none") -> dict:
    tracks, camera, sim = scan_case(scene, seed, outliers)
    T = sim.truth
    options = scan_options(scene, mode, reject, loss)
    res = reconstruct(tracks, camera, options, truth_points=np.asarray(T["points"], float))
    reflections = [s["reflection"] for s in res.stages if s.get("reflection")]
    verdict = assess_points(res)          # the command's verdict (reconstruct.scan.verdict), as it exits
    out = {"status": verdict.status, "message": "; ".join(verdict.reasons + [res.message])[:200],
           "usable": verdict.usable, "solve_status": res.status,
           "depth_reversals": int(res.depth_reversals), "angle_start": res.angle_start,
           "observations": len(tracks),
           "outlier_rows": int(sim.outlier.sum()), "reflections": reflections}
    if res.model is None:
        return out
    truth_points = np.asarray(T["points"], float)[res.track_ids]
    err = align_similarity(res.points_xyz, truth_points).rms
    mirrored = align_similarity(res.points_xyz, truth_points, allow_reflection=True).rms
    clean = ~np.isin(np.arange(len(tracks)), np.flatnonzero(sim.outlier))
    out.update(point_sigma=res.point_sigma, size=res.size)
    out.update(err3d=err, err3d_mirror=mirrored, rms_px=res.rms_px, rejected=int(res.rejected.sum()),
               n_points=int(res.model.n_points),
               predicted=predicted_rms(res, T, scene["noise_px"]) if outliers == 0 else None,
               clean_rows=int(clean.sum()))
    return out


def grid_observations(truth: dict, noise_px: float, dropout: float, rng: np.random.Generator,
                      swaps: float = 0.0, spurious: float = 0.0, blobs: float = 0.0,
                      motion: str = "turntable") -> tuple[GridObservations, np.ndarray]:
    """Dot centroids plus noise; ``dropout`` of the dots missing; then, on the labelled dots,
    ``swaps`` of them exchanged with a neighbour's label (pairs) and ``spurious`` of them moved to
    a point anywhere in the image (the solver's defence alone).

    With ``blobs`` the detections are labelled, as from images: per frame the seen dots' centroids,
    ``blobs`` of them replaced by a blob anywhere in the image, shuffled and labelled by
    :func:`calib.grid.track_grid` (``motion`` "turntable" checks each frame against the last good
    one). Returns the observations and the ``(frames, dots)`` mask of the labels that are not their
    dot (corrupted labels, or blobs taken for a dot)."""
    uv = np.array([[p if p is not None else [np.nan, np.nan] for p in fr] for fr in truth["centroids_px"]], float)
    uv = uv + rng.normal(0.0, noise_px, uv.shape)
    uv[rng.random(uv.shape[:2]) < dropout] = np.nan
    bad = np.zeros(uv.shape[:2], bool)
    seen = np.argwhere(np.isfinite(uv[..., 0]))
    status = ["found"] * len(uv)
    if blobs > 0:
        uv, status, bad = labelled_detections(uv, seen, blobs, rng, motion)
    n_swap = int(round(swaps * len(seen) / 2))
    for j, i in seen[rng.permutation(len(seen))[:n_swap]]:
        k = i + 1 if (i + 1) % TARGET.cols and np.isfinite(uv[j, min(i + 1, TARGET.n_dots - 1), 0]) else i - 1
        if 0 <= k < TARGET.n_dots and np.isfinite(uv[j, k, 0]) and not (bad[j, i] or bad[j, k]):
            uv[j, [i, k]] = uv[j, [k, i]]
            bad[j, [i, k]] = True
    clean = np.argwhere(np.isfinite(uv[..., 0]) & ~bad)
    n_spur = int(round(spurious * len(seen)))
    for j, i in clean[rng.permutation(len(clean))[:n_spur]]:
        uv[j, i] = rng.uniform([0, 0], [WIDTH - 1, HEIGHT - 1])
        bad[j, i] = True
    return GridObservations(TARGET, (WIDTH, HEIGHT), uv, status), bad


def labelled_detections(uv: np.ndarray, seen: np.ndarray, blobs: float, rng: np.random.Generator,
                        motion: str):
    """``(uv, status, bad)``: the dots ``uv (frames, dots, 2)`` (NaN: not seen) with ``blobs`` of
    the ``seen`` ones replaced by a blob anywhere in the image, as shuffled detections labelled by
    :func:`calib.grid.track_grid`; ``bad`` marks the labels more than 1 px from their own dot."""
    detections = uv.copy()
    for j, i in seen[rng.permutation(len(seen))[:int(round(blobs * len(seen)))]]:
        detections[j, i] = rng.uniform([0, 0], [WIDTH - 1, HEIGHT - 1])
    centres = [rng.permutation(d[np.isfinite(d[:, 0])]) for d in detections]
    labels = track_grid(centres, TARGET, turntable=motion == "turntable")
    out = np.full_like(uv, np.nan)
    for j, lab in enumerate(labels):
        if lab.found:
            out[j] = lab.uv
    # the grid's symmetric labellings (quarter turns of the 7x7 grid) are equally right and give
    # the same f, tilt and distance; the truth is compared in the one the first good frame chose
    first = next((j for j, lab in enumerate(labels) if lab.found), None)
    if first is not None:
        out = out[:, symmetry_of(out[first], uv[first])]
    bad = np.isfinite(out[..., 0]) & ~(np.linalg.norm(out - uv, axis=2) <= 1.0)
    return out, [lab.status for lab in labels], bad


def symmetry_of(labelled_uv: np.ndarray, true_uv: np.ndarray) -> np.ndarray:
    """The permutation of the grid's dots (one of its rotations) that best maps ``labelled_uv``
    onto ``true_uv``, both ``(rows*cols, 2)`` with NaN where missing."""
    idx = np.arange(TARGET.n_dots).reshape(TARGET.rows, TARGET.cols)
    perms = [np.rot90(idx, k).ravel() for k in ((0, 1, 2, 3) if TARGET.rows == TARGET.cols else (0, 2))]
    return min(perms, key=lambda perm: np.nanmedian(np.linalg.norm(labelled_uv[perm] - true_uv, axis=1)))


def run_calibration(scene: dict, seed: int, swaps: float = 0.0, spurious: float = 0.0,
                    blobs: float = 0.0, reject: bool = True, loss: str = "none",
                    screen: bool = True) -> dict:
    """One calibration of ``scene`` (see :func:`grid_observations` for the corruptions); ``loss``
    and ``screen`` are :class:`calib.calibrate.CalibrationOptions`' ``loss`` and ``screen_labels``."""
    sim = simulate("grid", "szeliski93-calib", tracks_only=True, seed=seed, **rig_overrides(scene))
    T = sim.truth
    obs, bad = grid_observations(T, scene["noise_px"], scene["dropout"], np.random.default_rng(seed),
                                 swaps, spurious, blobs)
    res = calibrate(obs, CalibrationOptions(reject_sigma=3.0 if reject else None, loss=loss,
                                            screen_labels=screen))
    out = {"status": res.status, "message": res.message[:200], "usable": res.usable,
           "corrupted": int(bad.sum()), "frames_labelled": int(len(obs.frames_found()))}
    if not res.usable:
        return out
    js = res.to_json()
    f_true, d_true = T["K"][0][0], T["distance"]
    errors = {"f_px": js["f_px"] - f_true,
              "tilt_deg": js["tilt_deg"] - T["tilt_deg"],
              "distance": js["distance"] - d_true}
    floors = {"f_px": FLOOR_REL * f_true, "tilt_deg": FLOOR_TILT_DEG, "distance": FLOOR_REL * d_true}
    sig = {k: float(js["sigma"][k]) for k in errors}
    out.update(errors=errors, sigma=sig, floors=floors, rms_px=js["rms_px"], rejected=int(js["rejected"]),
               z={k: abs(errors[k]) / max(sig[k], 1e-300) for k in errors})
    return out


def classify(scene: dict, out: dict) -> str:
    """``ok``, ``refused``, ``wrong``, ``reversed`` or ``exception`` (see the module docstring)."""
    if "exception" in out:
        return "exception"
    if not out["usable"]:
        return "refused"
    if scene["workflow"] == "calibration":
        ok = all(abs(out["errors"][k]) <= 3 * out["sigma"][k] + out["floors"][k] for k in out["errors"])
        return "ok" if ok else "wrong"
    limit = 3 * out["predicted"] + FLOOR_REL * SPHERE_SIZE
    if out["err3d"] <= limit:
        return "ok"
    return "reversed" if out["err3d_mirror"] <= limit else "wrong"


def run_scene(scene: dict, seed: int) -> dict:
    t0 = time.process_time()
    try:
        if scene["workflow"] == "calibration":
            out = run_calibration(scene, seed)
        else:
            out = run_scan(scene, seed, scene["workflow"])
    except ValueError as e:
        if "out of view" in str(e) or "behind the camera" in str(e):
            raise                                         # the draw, not the estimator: redraw
        out = {"exception": f"ValueError: {e}"[:300], "usable": False}
    except Exception as e:  # a bug in the estimator: record it, keep sweeping
        out = {"exception": f"{type(e).__name__}: {e}"[:300], "usable": False,
               "where": traceback.format_exc().splitlines()[-3][:200]}
    out["cpu_s"] = time.process_time() - t0
    out["outcome"] = classify(scene, out)
    return out


# -- commands ---------------------------------------------------------------------------------------------

def envelope(args) -> None:
    records, start = [], time.monotonic()
    per_workflow = {w: 0 for w in args.workflows}
    redraws = {w: 0 for w in args.workflows}
    k = 0
    while min(per_workflow.values()) < args.scenes and time.monotonic() - start < args.budget_s:
        for w in args.workflows:
            if per_workflow[w] >= args.scenes:
                continue
            seed = 1000 * WORKFLOWS.index(w) + k
            rng = np.random.default_rng([args.seed, WORKFLOWS.index(w), k])
            for _ in range(200):
                scene = draw_scene(rng, w)
                if args.inside and not in_envelope(scene):
                    continue
                try:
                    out = run_scene(scene, seed)
                    break
                except ValueError:
                    redraws[w] += 1
            else:
                continue
            records.append({"seed": seed, "scene": scene, "result": out})
            per_workflow[w] += 1
            print(f"{w:11s} {per_workflow[w]:4d} fov {scene['fov_deg']:5.1f} rot {scene['total_deg']:5.1f} "
                  f"frames {scene['frames']:2d} noise {scene['noise_px']:.2f}: {out['outcome']}"
                  + (f" ({out.get('status')})" if out["outcome"] != "ok" else ""), file=sys.stderr)
        k += 1
        Path(args.json).write_text(json.dumps({"records": records, "redraws": redraws,
                                               "wall_s": time.monotonic() - start,
                                               "budget_s": args.budget_s, "target": args.scenes}, default=float))


OUTLIER_FRACTIONS = (0.0, 0.01, 0.05, 0.10, 0.20)
#: one in-envelope scene per workflow for the outlier sweep (documented in docs/reliability.md)
OUTLIER_SCENES = {
    "turntable": dict(workflow="turntable", fov_deg=40.0, f_px=0.5 * WIDTH / np.tan(np.radians(20.0)),
                      fill=0.5, tilt_deg=135.0, distance=SPHERE_SIZE / (0.5 * 2 * np.tan(np.radians(20.0))),
                      frames=12, total_deg=60.0, step_deg=5.0, noise_px=0.5, dropout=0.1),
    "calibration": dict(workflow="calibration", fov_deg=40.0, f_px=0.5 * WIDTH / np.tan(np.radians(20.0)),
                        fill=0.6, tilt_deg=135.0,
                        distance=GRID_EXTENT_MM / (0.6 * 2 * np.tan(np.radians(20.0))),
                        frames=12, total_deg=90.0, step_deg=7.5, noise_px=0.5, dropout=0.05),
}


#: the calibration's corruptions: (keyword of run_calibration, labels screened by their frame's
#: robust homography) per kind (docs/reliability.md)
CALIBRATION_OUTLIERS = {"swapped labels": ("swaps", True), "spurious labels": ("spurious", True),
                        "spurious blobs": ("blobs", True),
                        "swapped labels, unscreened": ("swaps", False),
                        "spurious labels, unscreened": ("spurious", False)}
#: (3-sigma rejection, robust loss) pairs measured per workflow
DEFENCES = {"turntable": ((True, "none"), (False, "none"), (False, "cauchy"), (True, "cauchy")),
            "calibration": ((True, "none"), (False, "none"), (False, "cauchy"), (True, "cauchy"))}


def outliers(args) -> None:
    rows = []
    for workflow in args.workflows:
        scene = OUTLIER_SCENES[workflow]
        kinds = ("tracks",) if workflow == "turntable" else tuple(CALIBRATION_OUTLIERS)
        for kind in kinds:
            for frac in OUTLIER_FRACTIONS:
                for reject, loss in DEFENCES[workflow]:
                    for seed in range(args.seeds):
                        t0 = time.process_time()
                        if workflow == "turntable":
                            out = run_scan(scene, seed, "turntable", outliers=frac, reject=reject, loss=loss)
                        else:
                            corruption, screen = CALIBRATION_OUTLIERS[kind]
                            out = run_calibration(scene, seed, reject=reject, loss=loss, screen=screen,
                                                  **{corruption: frac})
                        out["cpu_s"] = time.process_time() - t0
                        rows.append({"workflow": workflow, "kind": kind, "fraction": frac, "reject": reject,
                                     "loss": loss, "seed": seed, "result": out})
                        print(f"{workflow} {kind} {frac:.2f} reject={reject} seed {seed}: "
                              f"{out.get('err3d', out.get('errors'))}", file=sys.stderr)
                Path(args.json).write_text(json.dumps({"rows": rows, "scenes": OUTLIER_SCENES}, default=float))


def outlier_groups(data) -> dict:
    """``{(workflow, kind, reject, loss): {fraction: (usable, n, error, error / clean)}}``: the error is
    the RMS over the seeds (scan: 3D RMS after similarity; calibration: the errors of f, tilt and
    distance in units of the clean case's mean standard deviations)."""
    groups = {}
    for r in data["rows"]:
        key = (r["workflow"], r["kind"], r["reject"], r.get("loss", "none"))
        groups.setdefault(key, {}).setdefault(r["fraction"], []).append(r)
    out = {}
    for key, by_frac in groups.items():
        usable_clean = [x["result"] for x in by_frac.get(0.0, []) if x["result"]["usable"]]
        if key[0] == "calibration":
            sig = {k: np.mean([x["sigma"][k] for x in usable_clean]) for k in ("f_px", "tilt_deg", "distance")}
            values = lambda res: [res["errors"][k] / sig[k] for k in sig]
        else:
            values = lambda res: [res["err3d"]]
        measure = {}
        for frac, rs in by_frac.items():
            e = [values(x["result"]) for x in rs if x["result"]["usable"]]
            measure[frac] = (len(e), len(rs), float(np.sqrt(np.mean(np.square(e)))) if e else float("nan"))
        base = measure[0.0][2]
        out[key] = {f: (u, n, m, m / base) for f, (u, n, m) in sorted(measure.items())}
    return out


def outlier_table(data) -> str:
    """The scan rows one per line; the calibration rows as :func:`calibration_outlier_table`."""
    groups = outlier_groups(data)
    lines = ["| workflow | outliers | fraction | 3σ rejection | robust loss | usable | error | × clean |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for (workflow, kind, reject, loss), rows in groups.items():
        if workflow == "calibration":
            continue
        for frac, (usable, n, m, rel) in rows.items():
            lines.append(f"| {workflow} | {kind} | {100 * frac:.0f} % | {'yes' if reject else 'no'} | "
                         f"{loss} | {usable}/{n} | {m:.3g} | {rel:.2f} |")
    return "\n".join(lines) + "\n\n" + calibration_outlier_table(groups)


def calibration_outlier_table(groups) -> str:
    """One row per (corruption, fraction), one column per defence: ``× clean (error in clean σ)``,
    with the usable count where not every seed was."""
    defences = DEFENCES["calibration"]
    names = [("3σ" if reject else "no rejection") + ("" if loss == "none" else f" + {loss}")
             for reject, loss in defences]
    lines = ["| calibration | fraction | " + " | ".join(names) + " |",
             "| --- | --- | " + " | ".join("---" for _ in names) + " |"]
    for kind in CALIBRATION_OUTLIERS:
        present = [groups.get(("calibration", kind, reject, loss)) for reject, loss in defences]
        if not any(present):
            continue
        for frac in OUTLIER_FRACTIONS:
            cells = []
            for rows in present:
                if not rows or frac not in rows:
                    cells.append("-")
                    continue
                usable, n, m, rel = rows[frac]
                cells.append(f"{rel:.2f}× ({m:.2g} σ)" + ("" if usable == n else f", {usable}/{n} usable"))
            lines.append(f"| {kind} | {100 * frac:.0f} % | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def outlier_figure(data, path: Path) -> None:
    """One panel per workflow: colour = kind of outlier, line style = defence."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    groups = outlier_groups(data)
    workflows = list(dict.fromkeys(w for w, *_ in groups))
    kinds = list(dict.fromkeys(k for _, k, *_ in groups))
    styles = {(True, "none"): "-", (False, "none"): ":", (False, "cauchy"): "-.", (True, "cauchy"): "--"}
    names = {(True, "none"): "3σ rejection", (False, "none"): "no rejection",
             (False, "cauchy"): "Cauchy loss", (True, "cauchy"): "3σ + Cauchy"}
    colours = plt.get_cmap("tab10").colors
    fig, axes = plt.subplots(1, len(workflows), figsize=(5.5 * len(workflows), 4.6), squeeze=False,
                             sharey=True)
    for ax, workflow in zip(axes[0], workflows):
        for (w, kind, reject, loss), rows in groups.items():
            if w != workflow:
                continue
            ax.plot([100 * f for f in rows], [v[3] for v in rows.values()], marker="o", ms=3,
                    ls=styles.get((reject, loss), "-"), color=colours[kinds.index(kind) % 10])
        ax.axhline(1.2, color="grey", lw=1, ls="--")
        ax.set_yscale("log")
        ax.set_xlabel("gross outliers, % of observations")
        ax.set_title(workflow, fontsize=10)
    axes[0][0].set_ylabel("error / error of the clean case (RMS over seeds)")
    handles = [Line2D([], [], color=colours[i % 10], marker="o", ms=3, label=k) for i, k in enumerate(kinds)]
    handles += [Line2D([], [], color="k", ls=st, label=names[key]) for key, st in styles.items()]
    axes[0][-1].legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle("Outliers: error against the clean case (grey dashed: 1.2x)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90, bbox_inches="tight")


def ratio(records) -> str:
    """RMS over the successful runs of the error in units of its prediction (1 for an efficient
    estimator whose prediction is right): scans err3d / predicted, calibration the z-scores."""
    z = []
    for r in records:
        res = r["result"]
        if res["outcome"] != "ok":
            continue
        if "z" in res:
            z += list(res["z"].values())
        elif res.get("predicted"):
            z.append(res["err3d"] / res["predicted"])
    return f"{np.sqrt(np.mean(np.square(z))):.2f}" if z else "-"


def envelope_tables(data) -> str:
    recs = data["records"]
    out = []
    for w in WORKFLOWS:
        rs = [r for r in recs if r["scene"]["workflow"] == w]
        if not rs:
            continue
        inside = [r for r in rs if in_envelope(r["scene"])]
        count = lambda group, o: sum(r["result"]["outcome"] == o for r in group)
        out.append(f"| {w} | {len(rs)} | {count(rs, 'ok')} ({100 * count(rs, 'ok') / len(rs):.0f} %) | "
                   f"{len(inside)} | {count(inside, 'ok')}"
                   f" ({100 * count(inside, 'ok') / max(len(inside), 1):.1f} %) | "
                   + " | ".join(f"{count(rs, o)}/{count(inside, o)}" for o in ("refused", "wrong", "reversed", "exception"))
                   + f" | {sum(r['result'].get('depth_reversals', 0) > 0 for r in rs)}"
                   f" ({sum(r['result'].get('depth_reversals', 0) > 0 and r['result']['outcome'] == 'ok' for r in rs)} ok)"
                   f" | {ratio(rs)} |")
    head = ["| workflow | scenes | success | inside envelope | success inside | refused (all/inside) | "
            "wrong | reversed | exception | reflection kept (then ok) | error / prediction |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    return "\n".join(head + out)


def within_limit(res: dict) -> bool:
    """A scan's 3D error within 3x its prediction (plus the floor); False without an error."""
    return "err3d" in res and res.get("predicted") is not None and (
        res["err3d"] <= 3 * res["predicted"] + FLOOR_REL * SPHERE_SIZE)


def scan_diagnostics(data) -> str:
    """Two markdown tables over the scan runs: the refusals by status (and how many of them were
    within 3x all the same: a refusal of a good answer), and the depth checks (section 10): run,
    reflection kept, and, against the truth each branch's error, how often the kept branch was the
    better one by 2x (a fix), the worse one by 2x, and the choice undecided (``ambiguous``)."""
    refused = ["| workflow | refused | by status | of them within 3× all the same | wrong, usable |",
               "| --- | --- | --- | --- | --- |"]
    depth = ["| workflow | depth checks | reflection kept | kept, 2× better than the other (fixed) | "
             "kept, 2× worse | not kept, 2× worse than the reflection | ambiguous |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for w in ("turntable", "free"):
        rs = [r for r in data["records"] if r["scene"]["workflow"] == w]
        if not rs:
            continue
        ref = [r for r in rs if r["result"]["outcome"] == "refused"]
        statuses = Counter(r["result"].get("status") for r in ref)
        good = sum(within_limit(r["result"]) for r in ref)
        wrong = sum(r["result"]["outcome"] in ("wrong", "reversed") for r in rs)
        refused.append(f"| {w} | {len(ref)} | " + ", ".join(f"{k} {v}" for k, v in sorted(statuses.items()))
                       + f" | {good} | {wrong} |")
        checks = [v for r in rs for v in r["result"].get("reflections", []) if "err3d_kept" in v]
        kept = [v for v in checks if v["reflected"]]
        depth.append(f"| {w} | {len(checks)} | {len(kept)} | "
                     f"{sum(2 * v['err3d_kept'] < v['err3d_discarded'] for v in kept)} | "
                     f"{sum(v['err3d_kept'] > 2 * v['err3d_discarded'] for v in kept)} | "
                     f"{sum(v['err3d_kept'] > 2 * v['err3d_discarded'] for v in checks if not v['reflected'])} | "
                     f"{sum(ambiguous(v) for v in checks)} |")
    return "\n".join(refused) + "\n\n" + "\n".join(depth)


#: the documented envelope (docs/reliability.md), read off the 200-scene sweep (seed 9) and checked
#: on fresh in-envelope draws (``--inside``, seed 10). With the pairs start of the angles the scans
#: hold over every draw of the turntable (steps up to 90 degrees, the camera up to 80 degrees above
#: the table); free motion needs 20 degrees in all and a field of view of 15 (below, a mirror image
#: in depth fits as well: refused as ``ambiguous``)
ENVELOPE = {"calibration": dict(max_step_deg=360.0, min_total_deg=0.0, min_fov_deg=5.0, max_tilt_deg=170.0),
            "turntable": dict(max_step_deg=360.0, min_total_deg=0.0, min_fov_deg=5.0, max_tilt_deg=170.0),
            "free": dict(max_step_deg=360.0, min_total_deg=20.0, min_fov_deg=15.0, max_tilt_deg=170.0)}


def in_envelope(scene: dict) -> bool:
    e = ENVELOPE[scene["workflow"]]
    return (scene["step_deg"] <= e["max_step_deg"] and scene["total_deg"] >= e["min_total_deg"]
            and scene["fov_deg"] >= e["min_fov_deg"] and scene["tilt_deg"] <= e["max_tilt_deg"])


def envelope_figure(data, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    colours = {"ok": "tab:green", "refused": "tab:orange", "wrong": "tab:red", "reversed": "tab:purple",
               "exception": "black"}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), sharey=True)
    for ax, w in zip(axes, WORKFLOWS):
        rs = [r for r in data["records"] if r["scene"]["workflow"] == w]
        for outcome, colour in colours.items():
            sel = [r for r in rs if r["result"]["outcome"] == outcome]
            if sel:
                ax.scatter([r["scene"]["step_deg"] for r in sel], [r["scene"]["total_deg"] for r in sel],
                           s=[14 + 30 * r["scene"]["noise_px"] for r in sel], c=colour,
                           label=f"{outcome} ({len(sel)})", alpha=0.8, edgecolors="none")
        e = ENVELOPE[w]
        if e["max_step_deg"] < 360:
            ax.axvline(e["max_step_deg"], color="grey", ls="--", lw=1)
        if e["min_total_deg"] > 0:
            ax.axhline(e["min_total_deg"], color="grey", ls="--", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        fov = f", field of view >= {e['min_fov_deg']:g} deg" if e["min_fov_deg"] > 5 else ""
        fov += f", tilt <= {e['max_tilt_deg']:g} deg" if e["max_tilt_deg"] < 170 else ""
        ax.set_title(f"{w}: {len(rs)} scenes{fov}", fontsize=10)
        ax.set_xlabel("rotation per frame, degrees (log)")
        ax.legend(fontsize=8, loc="upper left")
    axes[0].set_ylabel("total rotation, degrees (log)")
    fig.suptitle("Outcome per seeded scene (marker size ~ noise 0-1 px); dashed: the documented envelope")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def report(args) -> None:
    if args.envelope:
        data = json.loads(Path(args.envelope).read_text())
        print(envelope_tables(data))
        print()
        print(scan_diagnostics(data))
        print()
        envelope_figure(data, ROOT / "docs" / "images" / "reliability_envelope.png")
        for r in data["records"]:
            if r["result"]["outcome"] != "ok":
                s, res = r["scene"], r["result"]
                print(f"{s['workflow']:11s} seed {r['seed']:5d} fov {s['fov_deg']:5.1f} tilt {s['tilt_deg']:5.1f} "
                      f"rot {s['total_deg']:5.1f} frames {s['frames']:2d} noise {s['noise_px']:.2f} "
                      f"drop {s['dropout']:.2f} -> {res['outcome']} {res.get('status', '')} "
                      f"{res.get('exception', '')} err {res.get('err3d', res.get('z'))} pred {res.get('predicted')}")
        print(f"redraws (target out of view): {data['redraws']}, wall {data['wall_s']:.0f} s of a "
              f"{data['budget_s']:.0f} s budget, target {data['target']} scenes per workflow")
    if args.outliers:
        data = json.loads(Path(args.outliers).read_text())
        print(outlier_table(data))
        outlier_figure(data, ROOT / "docs" / "images" / "reliability_outliers.png")


#: DESIGN.md's sphere table, ``{(motion, sigma px): {step deg: bound}}``, quoted beside the computed bound
DESIGN_SPHERE = {("free", 0.5): {1: 13.5, 2: 6.5, 4: 2.5, 8: 1.1}, ("free", 0.1): {1: 2.7, 2: 1.2, 4: 0.5, 8: 0.2},
                 ("turntable", 0.5): {1: 7.1, 2: 3.5, 4: 1.8, 8: 0.9}}


def bound_scatter(mode: str, step_deg: float, noise_px: float, draws: int, seed: int = 1) -> dict:
    """The sphere test's bound beside the scatter over ``draws`` Gaussian draws: of the linearised
    estimate (one Gauss-Newton step from the truth) and of LM from the truth, each aligned to the
    truth by :func:`align_similarity`."""
    sim = simulate("object", "szeliski93-sphere", tracks_only=True, seed=0, noise=0.0, step_deg=step_deg)
    tracks, camera = tracks_and_camera(sim)
    res = reconstruct(tracks, camera, SfmOptions(mode=mode, reject_sigma=None, sigma_px=max(noise_px, 0.05)))
    m, x_true = res.model, truth_params(res, sim.truth)
    J = dense_jacobian(m, x_true)
    sigma_model = 1.0 / m.sqrt_info[0, 0, 0]
    active, k = m.point_active.ravel(), int(m.point_active.sum())
    exact = m.project(x_true)
    rng = np.random.default_rng(seed)
    linear, lm = [], []
    for _ in range(draws):
        noise = rng.normal(0.0, noise_px, exact.shape)
        d = np.zeros(x_true.points.size)
        d[active] = np.linalg.lstsq(J, (noise / sigma_model).ravel(), rcond=None)[0][:k]
        linear.append(align_similarity(x_true.points + d.reshape(-1, 3), x_true.points).rms)
        noisy = TurntableModel(m.ipoint, m.iframe, exact + noise, n_points=m.n_points, n_frames=m.n_frames,
                               motion=m.motion, projection=m.projection, sqrt_info=m.sqrt_info,
                               point_active=m.point_active, frame_active=m.frame_active,
                               global_active=m.global_active)
        fit = solve(noisy, x_true, SolveOptions(solver="schur", reject_sigma=None, max_iterations=200))
        lm.append(align_similarity(fit.params.points, x_true.points).rms)
    rms = lambda a: float(np.sqrt(np.mean(np.square(a))))
    return {"bound": predicted_rms(res, sim.truth, noise_px), "linear_rms": rms(linear), "lm_rms": rms(lm),
            "lm_median": float(np.median(lm)), "linear_median": float(np.median(linear))}


def bounds(args) -> None:
    """The sphere test's Cramér-Rao bounds against DESIGN.md's table and the scatter over draws."""
    print("| motion | Δθ | σ px | DESIGN.md | bound (RMS) | linearised: RMS | median | LM from the truth: RMS | median |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for mode, step, noise in args.cases:
        quoted = DESIGN_SPHERE.get((mode, noise), {}).get(int(step), "")
        r = bound_scatter(mode, step, noise, args.draws)
        print(f"| {mode} | {step:g}° | {noise:g} | {quoted} | {r['bound']:.3g} | {r['linear_rms']:.3g} | "
              f"{r['linear_median']:.3g} | {r['lm_rms']:.3g} | {r['lm_median']:.3g} |", flush=True)


def bound_case(text: str) -> tuple:
    mode, step, noise = text.split(":")
    return mode, float(step), float(noise)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    e = sub.add_parser("envelope", help="seeded random scenes per workflow")
    e.add_argument("--scenes", type=int, default=200, help="scenes per workflow (default 200)")
    e.add_argument("--budget-s", type=float, default=3600.0, help="stop after this many seconds")
    e.add_argument("--workflows", nargs="+", choices=WORKFLOWS, default=list(WORKFLOWS))
    e.add_argument("--seed", type=int, default=9)
    e.add_argument("--inside", action="store_true", help="draw only scenes inside the documented envelope")
    e.add_argument("--json", default="/tmp/robustness_envelope.json")
    o = sub.add_parser("outliers", help="gross outliers in tracks and dot detections")
    o.add_argument("--seeds", type=int, default=5)
    o.add_argument("--workflows", nargs="+", choices=tuple(OUTLIER_SCENES), default=list(OUTLIER_SCENES))
    o.add_argument("--json", default="/tmp/robustness_outliers.json")
    b = sub.add_parser("bounds", help="the sphere test's Cramér-Rao bounds against the scatter over draws")
    b.add_argument("--draws", type=int, default=300)
    b.add_argument("--cases", type=bound_case, nargs="+", metavar="MODE:STEP:SIGMA",
                   default=[bound_case(c) for c in ("free:1:0.1", "free:1:0.5", "free:2:0.5", "free:4:0.5",
                                                    "turntable:1:0.5", "turntable:4:0.5")])
    r = sub.add_parser("report", help="markdown tables and figures from the JSON files")
    r.add_argument("--envelope")
    r.add_argument("--outliers")
    args = ap.parse_args(argv)
    {"envelope": envelope, "outliers": outliers, "report": report, "bounds": bounds}[args.command](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
