"""Scan benchmarks: seconds per iteration against scipy, a simulated full turn from images, and
the Oxford dinosaur.

``timing`` (default) -- seconds per Levenberg-Marquardt iteration of turntable SfM.

2,000 and 10,000 points on a sphere (diameter 100) over 96 turntable frames of 3.75°, a point seen
where its normal faces the camera (about half the points per frame), 0.5 px noise, camera known:
the final stage of ``reconstruct.scan.sfm``. Both solvers start from the same perturbed truth and run
the same number of iterations on the same residuals and analytic Jacobian:

* the engine's ``schur`` solver (``reconstruct.engine.solve``);
* ``scipy.optimize.least_squares(method="trf", tr_solver="lsmr")`` with the sparse Jacobian
  assembled from the model's blocks.

    .venv/bin/python bench/scan.py timing --points 2000 10000 --iterations 5 --json out.json

``turn360`` -- a rendered ``turntable-sim`` sequence over a full turn, tracked with the settings
of :func:`turn360_trackers` and reconstructed with the camera known and (unless ``--no-guess``)
with the camera estimated from the default guess: every track's truth class
(:func:`classify_tracks`), 3D error after the best similarity for the tracks that follow a true
point (``match_tracks``), distance of every point to the true surface (camera known: the object
frame is the truth's) and its share per track class, angle steps, focal length.

    .venv/bin/python bench/scan.py turn360 SEQ_DIR --figure docs/images/scan_turn360_cube.png

``dinosaur`` -- the Oxford dinosaur tracks (36 views, no calibration: camera from the default
guess, refined): recovered angle steps against those of Oxford's camera matrices, median
reprojection error, figure ``docs/images/scan_dino.png``.

    .venv/bin/python bench/scan.py dinosaur --figure docs/images/scan_dino.png
    .venv/bin/python bench/scan.py dinosaur --markdown      # the table of docs/turntable-scan.md
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from scipy.io import loadmat  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from reconstruct.engine import SolveOptions, solve  # noqa: E402
from reconstruct.geometry.model import TurntableModel, look_at, recommended_masks  # noqa: E402
from reconstruct.geometry.problem import Params  # noqa: E402
from reconstruct.geometry.rotations import quat_from_matrix  # noqa: E402
from reconstruct.geometry.rig import Camera  # noqa: E402
from reconstruct.scan.options import SfmOptions  # noqa: E402
from reconstruct.scan.sfm import reconstruct  # noqa: E402
from reconstruct.features.tracks import Tracks  # noqa: E402


def make_problem(n_points: int, n_frames: int = 96, noise_px: float = 0.5, seed: int = 0):
    """``(model, start, truth)`` of a turntable scan with the camera known."""
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(n_points, 3))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    xyz = 50.0 * normals
    theta = np.radians(np.arange(n_frames) * 360.0 / n_frames)
    R_ct, t_ct = look_at(np.array([0.0, -707.1, 707.1]))
    centre = -R_ct.T @ t_ct
    i_pt, i_fr = np.meshgrid(np.arange(n_points), np.arange(n_frames), indexing="ij")
    i_pt, i_fr = i_pt.ravel(), i_fr.ravel()
    c, s = np.cos(theta[i_fr]), np.sin(theta[i_fr])
    n_table = np.stack([c * normals[i_pt, 0] - s * normals[i_pt, 1],
                        s * normals[i_pt, 0] + c * normals[i_pt, 1], normals[i_pt, 2]], axis=1)
    p_table = 50.0 * n_table
    seen = np.einsum("nk,nk->n", n_table, centre - p_table) > 0
    i_pt, i_fr = i_pt[seen], i_fr[seen]
    dummy = TurntableModel(i_pt, i_fr, np.zeros((i_pt.size, 2)), n_points=n_points, n_frames=n_frames)
    truth = dummy.initial_params(xyz, theta=theta, q_cam_table=quat_from_matrix(R_ct), t=t_ct,
                                 f=2000.0, pp=np.array([639.5, 479.5]))
    uv = dummy.project(truth) + rng.normal(scale=noise_px, size=(i_pt.size, 2))
    model = TurntableModel(i_pt, i_fr, uv, n_points=n_points, n_frames=n_frames, sigma_px=noise_px)
    pa, fa, ga = recommended_masks(model, "sfm_known_camera")
    model.point_active, model.frame_active, model.global_active = pa, fa, ga
    start = truth.copy()
    start.points += rng.normal(scale=2.0, size=start.points.shape)
    start.frames[1:, 0] += np.radians(rng.normal(scale=0.5, size=n_frames - 1))
    return model, start, truth


def scipy_functions(model: TurntableModel, start: Params):
    """``(x0, fun, jac, unpack)`` over the active parameters (points, then theta of frames 1..)."""
    n, P = model.n_observations, model.n_points
    active_frames = np.flatnonzero(model.frame_active[:, 0])
    frame_col = np.full(model.n_frames, -1)
    frame_col[active_frames] = 3 * P + np.arange(active_frames.size)
    rows = np.arange(2 * n).reshape(n, 2)
    pt_rows = np.repeat(rows[:, :, None], 3, axis=2)
    pt_cols = np.broadcast_to((3 * model.ipoint)[:, None, None] + np.arange(3)[None, None, :], (n, 2, 3))
    fr_sel = frame_col[model.iframe] >= 0
    n_cols = 3 * P + active_frames.size

    def unpack(x):
        p = start.copy()
        p.points[...] = x[:3 * P].reshape(P, 3)
        p.frames[active_frames, 0] = x[3 * P:]
        return p

    def fun(x):
        return model.evaluate(unpack(x), jacobians=False).residuals.ravel()

    def jac(x):
        ev = model.evaluate(unpack(x), jacobians=True)
        data = [ev.J_point.ravel(), ev.J_frame[fr_sel, :, 0].ravel()]
        r = [pt_rows.ravel(), rows[fr_sel].ravel()]
        cidx = [pt_cols.ravel(), np.repeat(frame_col[model.iframe[fr_sel]], 2)]
        return sp.csr_matrix((np.concatenate(data), (np.concatenate(r), np.concatenate(cidx))),
                             shape=(2 * n, n_cols))

    x0 = np.concatenate([start.points.ravel(), start.frames[active_frames, 0]])
    return x0, fun, jac, unpack


def bench(n_points: int, iterations: int) -> dict:
    model, start, truth = make_problem(n_points)
    t0 = time.perf_counter()
    res = solve(model, start, SolveOptions(solver="schur", max_iterations=iterations, reject_sigma=None,
                                           function_tolerance=0, parameter_tolerance=0,
                                           gradient_tolerance=0))
    t_engine = time.perf_counter() - t0
    x0, fun, jac, unpack = scipy_functions(model, start)
    t0 = time.perf_counter()
    sol = least_squares(fun, x0, jac=jac, method="trf", tr_solver="lsmr", x_scale="jac",
                        max_nfev=iterations, ftol=1e-15, xtol=1e-15, gtol=1e-15)
    t_scipy = time.perf_counter() - t0
    rms = lambda c, n: float(np.sqrt(2 * c / (2 * n)))
    return {"points": n_points, "frames": model.n_frames, "observations": model.n_observations,
            "seen_fraction": model.n_observations / (n_points * model.n_frames),
            "engine_s_per_iteration": t_engine / max(res.iterations, 1), "engine_iterations": res.iterations,
            "engine_final_rms_sigma": rms(res.cost, model.n_observations),
            "scipy_s_per_iteration": t_scipy / max(sol.nfev, 1), "scipy_evaluations": int(sol.nfev),
            "scipy_final_rms_sigma": rms(sol.cost, model.n_observations)}


REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"


def read_viff(path) -> Tracks:
    """Oxford's ``viff.xy``: one row per track, (row, column) pairs per frame in this copy
    (PROVENANCE.txt), -1 where unobserved; returned as (u = column, v = row)."""
    a = np.loadtxt(path)
    track, frame = np.nonzero(a[:, 0::2] >= 0)
    return Tracks(frame.astype(np.int64), track.astype(np.int64),
                  np.c_[a[track, 2 * frame + 1], a[track, 2 * frame]])


def oxford_steps_deg(path) -> np.ndarray:
    """Per-step turntable angles of Oxford's cameras: ``inv(M_i) M_{i+1}`` is a rotation about z."""
    P = loadmat(path)["P"]
    M = [P[0, i][:, :3] for i in range(P.shape[1])]
    return np.array([np.degrees(np.arctan2(*(np.linalg.inv(M[i]) @ M[i + 1])[[1, 0], 0]))
                     for i in range(len(M) - 1)])


def views(ax_side, ax_top, xyz, title, truth=None):
    for ax, (a, b), name in ((ax_side, (0, 2), "side (x-z)"), (ax_top, (0, 1), "top (x-y)")):
        if truth is not None:
            ax.scatter(truth[:, a], truth[:, b], s=4, c="0.7", label="truth")
        ax.scatter(xyz[:, a], xyz[:, b], s=3, c="tab:blue", label="reconstructed")
        ax.set_aspect("equal")
        ax.set_title(f"{title}: {name}")
    if truth is not None:
        ax_side.legend(loc="lower right", fontsize=7)


def dinosaur(args):
    folder = REALDATA / "oxford_dinosaur"
    if not folder.is_dir():
        sys.exit(f"bench/scan.py: {folder} is absent")
    tracks = read_viff(folder / "viff.xy")
    truth_steps = oxford_steps_deg(folder / "dino_Ps_original_oxford.mat")
    camera = Camera.guess((720, 576))
    t0 = time.perf_counter()
    res = reconstruct(tracks, camera, SfmOptions(mode="turntable", refine_camera=True))
    seconds = time.perf_counter() - t0
    j = res.to_json()
    steps = np.diff(res.angles_deg())
    sign = np.sign(np.mean(steps))      # the rotation sense depends on the (unknown) axis direction
    steps = sign * steps
    out = {"status": res.status, "seconds": seconds, "tracks": int(tracks.n_tracks),
           "points": j["n_points"], "observations": j["observations"], "rejected": j["rejected"],
           "tracks_rejected": j["tracks_rejected"], "rms_px": j["rms_px"],
           "median_error_px": j["median_error_px"], "f_px": j["f_px"], "tilt_deg": j["tilt_deg"],
           "iterations": j["iterations"], "steps_mean": float(steps.mean()), "steps_std": float(steps.std()),
           "oxford_steps_mean": float(truth_steps.mean()), "oxford_steps_std": float(truth_steps.std()),
           "step_difference_rms": float(np.sqrt(np.mean((steps - truth_steps) ** 2))),
           "step_difference_max": float(np.abs(steps - truth_steps).max()),
           "total_turn_deg": float(sign * (res.angles_deg()[-1] - res.angles_deg()[0])),
           "oxford_total_turn_deg": float(truth_steps.sum())}
    print(dinosaur_table(out) if args.markdown else json.dumps(out, indent=1))
    if args.figure:
        used = res.points_xyz
        fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
        views(ax[0], ax[1], used, "dinosaur")
        ax[2].plot(truth_steps, "o-", ms=3, label="Oxford cameras")
        ax[2].plot(steps, "s-", ms=3, label="recovered (camera estimated)")
        ax[2].set(xlabel="step (frame j to j+1)", ylabel="angle step (deg)",
                  title=f"steps: {steps.mean():.3f}±{steps.std():.3f} vs Oxford "
                        f"{truth_steps.mean():.3f}±{truth_steps.std():.3f}")
        ax[2].legend()
        fig.tight_layout()
        fig.savefig(args.figure, dpi=90)
    return out


def dinosaur_table(out: dict) -> str:
    """docs/turntable-scan.md's dinosaur table from :func:`dinosaur`'s numbers (the third column
    only where this bench measures Oxford's side)."""
    rows = [("angle step, mean ± std over 35 steps", f"{out['steps_mean']:.3f}° ± {out['steps_std']:.3f}°",
             f"{out['oxford_steps_mean']:.3f}° ± {out['oxford_steps_std']:.3f}°"),
            ("per-step difference, RMS / max", f"{out['step_difference_rms']:.3f}° / {out['step_difference_max']:.2f}°", ""),
            ("total turn, frame 0 to 35", f"{out['total_turn_deg']:.2f}°", f"{out['oxford_total_turn_deg']:.2f}°"),
            ("median / RMS reprojection error", f"{out['median_error_px']:.3f} px / {out['rms_px']:.3f} px", ""),
            ("points reconstructed", f"{out['points']} of {out['tracks']} tracks ({out['tracks_rejected']} rejected "
             f"as whole tracks, {out['tracks'] - out['points'] - out['tracks_rejected']} left with too few "
             "observations)", ""),
            ("observations rejected (3σ)", f"{out['rejected']} of {out['observations']}", ""),
            ("focal length, tilt", f"{out['f_px']:.0f} px, {out['tilt_deg']:.1f}° "
             f"({out['tilt_deg'] - 90:.0f}° above the table)", "")]
    lines = ["| quantity | recovered | Oxford's camera matrices |", "| --- | --- | --- |"]
    return "\n".join(lines + [f"| {a} | {b} | {c} |" for a, b, c in rows])


def surface_distance(shape: dict, xyz: np.ndarray) -> np.ndarray:
    """Distance of object-frame points to the true surface of turntable-sim's sphere, cube or can
    (centred at the origin, as ``turntable_sim.scenes.Shape`` builds them)."""
    kind, size = shape["kind"], shape["size"]
    if kind == "sphere":
        return np.abs(np.linalg.norm(xyz, axis=1) - size / 2)
    if kind == "cube":
        q = np.abs(xyz) - size / 2
        outside = np.linalg.norm(np.maximum(q, 0), axis=1)
        return outside + np.abs(np.minimum(q.max(axis=1), 0))
    r, h = size / 2, shape["height"] / 2
    d = np.c_[np.hypot(xyz[:, 0], xyz[:, 1]) - r, np.abs(xyz[:, 2]) - h]
    return np.linalg.norm(np.maximum(d, 0), axis=1) + np.abs(np.minimum(d.max(axis=1), 0))


def truth_rig_shape(truth: dict):
    """``(Rig, Shape)`` of a turntable-sim object scene, rebuilt from its ``truth.json``."""
    from turntable_sim.presets import build_rig
    from turntable_sim.scenes import Shape
    from turntable_sim.simulate import Randomness
    cfg = truth["config"]
    return (build_rig(cfg, Randomness(int(cfg["seed"]))),
            Shape(cfg["shape"], float(cfg["size"]), float(cfg["height"])))


def backproject_to_surface(rig, shape, tracks: Tracks) -> np.ndarray:
    """``(N, 3)`` object-frame point where the ray of each observation enters the true solid
    (NaN where it misses); ``rig, shape`` from :func:`truth_rig_shape`."""
    from turntable_sim.render import ray_solid
    X = np.full((len(tracks), 3), np.nan)
    K_inv = np.linalg.inv(rig.K)
    for j in np.unique(tracks.frame):
        rows = np.flatnonzero(tracks.frame == j)
        R, t = rig.pose_cam_obj(int(j))
        centre = -R.T @ t
        d = (np.c_[tracks.uv[rows], np.ones(rows.size)] @ K_inv.T) @ R     # rays in the object frame
        lam = ray_solid(shape, centre, d[:, 0], d[:, 1], d[:, 2])[0]
        hit = np.isfinite(lam)
        X[rows[hit]] = centre + lam[hit, None] * d[hit]
    return X


TRACK_CLASSES = ("fixed", "drifts", "slides", "jumps", "crosses-silhouette", "off-object")


def classify_tracks(truth: dict, tracks: Tracks) -> dict:
    """Truth class of every track of a turntable-sim object scene: ``{track id: (class, X)}``.

    Each observation's ray is intersected with the true solid; ``X`` (3,) is the median of those
    surface points (NaN if none), the point a track fixed on the surface would follow. Classes,
    first that applies: ``off-object`` (fewer than half the rays hit the solid: table, background),
    ``crosses-silhouette`` (some rays miss), ``jumps`` (the distance to ``X``'s projection changes
    by more than 2 px between consecutive frames: a switch to another feature), ``slides`` (that
    distance exceeds 2 px), ``drifts`` (its RMS exceeds 0.7 px), else ``fixed``. On the simulator's
    own blob centroids (72 frames of 5°, seed 5) 118 of 123 cube tracks and all 120 sphere tracks
    are ``fixed`` (the other 5: blobs across a cube edge).
    """
    rig, shape = truth_rig_shape(truth)
    X = backproject_to_surface(rig, shape, tracks)
    ids, inverse = np.unique(tracks.track, return_inverse=True)
    hit = np.isfinite(X[:, 0])
    hit_fraction = np.bincount(inverse, hit) / np.bincount(inverse)
    X_track = np.full((ids.size, 3), np.nan)
    for i in np.flatnonzero(hit_fraction > 0):
        X_track[i] = np.median(X[(inverse == i) & hit], axis=0)
    err = np.full(len(tracks), np.nan)                 # distance to the projection of X_track
    for j in np.unique(tracks.frame):
        rows = np.flatnonzero((tracks.frame == j) & (hit_fraction[inverse] > 0))
        err[rows] = np.linalg.norm(rig.project(X_track[inverse[rows]], int(j)) - tracks.uv[rows], axis=1)
    out = {}
    for i, t in enumerate(ids):
        rows = np.flatnonzero(inverse == i)
        e = err[rows[np.argsort(tracks.frame[rows])]]
        if hit_fraction[i] < 0.5:
            kind = "off-object"
        elif hit_fraction[i] < 1.0:
            kind = "crosses-silhouette"
        elif e.size > 1 and np.abs(np.diff(e)).max() > 2.0:
            kind = "jumps"
        elif e.max() > 2.0:
            kind = "slides"
        elif np.sqrt(np.mean(e ** 2)) > 0.7:
            kind = "drifts"
        else:
            kind = "fixed"
        out[int(t)] = (kind, X_track[i] if hit_fraction[i] >= 0.5 else np.full(3, np.nan))
    return out


def blob_radius_px(truth: dict) -> float:
    """Radius in pixels of a texture blob at the object's distance."""
    return truth["blob_radius"] * truth["K"][0][0] / truth["distance"]


def turn360_trackers(truth: dict, min_span_deg: float) -> dict:
    """The tracker settings compared by ``turn360``: ``{name: (function, options)}``.

    The tuned trackers keep tracks of at least ``min_span_deg / step`` frames (at least 2): a
    track over a short arc pins its point's depth only loosely.

    ``klt`` and ``mono-default`` are the command's defaults; the others set their scale from the
    blob radius ``r`` in pixels as docs/tracking.md recommends: KLT with a Shi–Tomasi block of the
    blob diameter, the monotonicity band-pass ``0.4 r`` / ``1.2 r`` with a deadband of 3 noise
    sigmas, linked through Lucas–Kanade flow within 3 px (``predict="flow"``), both polarities or
    the texture's (dark); ``mono-velocity`` links by the last velocity, as the tracker did before
    flow prediction, within 3 px per degree of the true step (blobs move up to 2.6 px per degree
    in these scenes).
    """
    from reconstruct.features.tracking import (KltOptions, MonotonicityOptions, deadband_for_noise, track_klt,
                                      track_monotonicity)
    r = blob_radius_px(truth)
    step_deg = float(np.mean(np.abs(np.diff(truth["angles_deg"]))))
    min_length = max(2, int(round(min_span_deg / step_deg)))
    s = round(0.4 * r, 1)
    block = 2 * int(round(r)) + 1
    mono = MonotonicityOptions(sigma_low_px=s, sigma_high_px=3 * s, max_blob_px=40, max_disp_px=3.0,
                               n_dead=deadband_for_noise(truth["render"]["noise_gray"], s, 3 * s),
                               predict="flow", min_length=min_length)
    return {"klt": (track_klt, KltOptions()),
            "mono-default": (track_monotonicity, MonotonicityOptions()),
            "klt-blob": (track_klt, KltOptions(block_size=block, min_length=min_length)),
            "mono": (track_monotonicity, mono),
            "mono-dark": (track_monotonicity, replace(mono, polarity="dark")),
            "mono-velocity": (track_monotonicity, replace(mono, predict="velocity",
                                                          max_disp_px=3.0 * step_deg))}


def class_shares(kinds: np.ndarray, d: np.ndarray) -> dict:
    """Per track class: points, RMS distance to the surface, share of the summed squares."""
    total = max(float(np.sum(d ** 2)), 1e-300)
    return {k: {"points": int(np.sum(kinds == k)), "rms": float(np.sqrt(np.mean(d[kinds == k] ** 2))),
                "share": float(np.sum(d[kinds == k] ** 2) / total)}
            for k in TRACK_CLASSES if np.any(kinds == k)}


def turn360(args):
    from reconstruct.features.images import list_images, read_images
    from reconstruct.scan.sfm import match_tracks
    seq = Path(args.seq)
    T = json.loads((seq / "truth.json").read_text())
    images = read_images(list_images(seq), eight_bit=True)
    rows = [(f, i, *uv) for f, per in enumerate(T["centroids_px"]) for i, uv in enumerate(per)
            if uv is not None]
    a = np.array(rows)
    true_tracks = Tracks(a[:, 0].astype(np.int64), a[:, 1].astype(np.int64), a[:, 2:4])
    P = np.array(T["points"])
    size = T["shape"]["size"]
    true_step = float(np.mean(np.diff(T["angles_deg"])))
    trackers = turn360_trackers(T, args.min_span_deg)
    results, figs = [], []
    for name in args.trackers:
        tracker, options = trackers[name]
        t0 = time.process_time()
        tracks = tracker(images, options).tracks
        track_cpu = time.process_time() - t0
        classes = classify_tracks(T, tracks)
        counts = {k: sum(1 for c, _ in classes.values() if c == k) for k in TRACK_CLASSES}
        matched = match_tracks(tracks, true_tracks)
        truth_points = np.full((int(tracks.track.max()) + 1, 3), np.nan)
        for k, v in matched.items():
            truth_points[k] = P[v]
        cameras = (("known", Camera.from_calib_json(T), False),
                   ("guess", Camera.guess(T["image_size"]), True))[:2 if args.guess else 1]
        for camera_name, camera, refine in cameras:
            t0 = time.process_time()
            res = reconstruct(tracks, camera, SfmOptions(mode="turntable", refine_camera=refine),
                              truth_points=truth_points)
            row = {"tracker": name, "camera": camera_name, "status": res.status,
                   "min_length": options.min_length,
                   "track_cpu_s": track_cpu, "solve_cpu_s": time.process_time() - t0,
                   "tracks": int(tracks.n_tracks), "track_classes": counts,
                   "tracks_matched_to_truth": len(matched), "object_size": size,
                   "true_step_deg": true_step}
            if res.usable:
                j = res.to_json()
                angles = np.array([x for x in j["angles_deg"] if x is not None])
                steps = np.diff(angles)
                row.update({"points": j["n_points"], "rms_px": j["rms_px"], "rejected": j["rejected"],
                            "tracks_rejected": j["tracks_rejected"], "f_px": j["f_px"],
                            "true_f_px": T["K"][0][0], "tilt_deg": j["tilt_deg"],
                            "turn_deg": float(angles[-1] - angles[0]),
                            "steps_mean": float(steps.mean()), "steps_std": float(steps.std()),
                            "err3d_matched": (j.get("err3d") or {}).get("similarity"),
                            "points_matched": int(np.sum(np.isin(res.track_ids, list(matched))))})
                if camera_name == "known":
                    d = surface_distance(T["shape"], res.points_xyz)
                    kinds = np.array([classes[int(t)][0] for t in res.track_ids])
                    row.update({"surface_distance_median": float(np.median(d)),
                                "surface_distance_rms": float(np.sqrt(np.mean(d ** 2))),
                                "point_classes": class_shares(kinds, d)})
                    figs.append((f"{name}, camera known", res.points_xyz))
            results.append(row)
            print(json.dumps(row), file=sys.stderr)
    if args.figure and figs:
        fig, ax = plt.subplots(2, len(figs), figsize=(5 * len(figs), 8), squeeze=False)
        for col, (title, xyz) in enumerate(figs):
            views(ax[0, col], ax[1, col], xyz, title, truth=P)
        fig.tight_layout()
        fig.savefig(args.figure, dpi=90)
    print(json.dumps(results, indent=1))
    return results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what")
    t = sub.add_parser("timing")
    t.add_argument("--points", type=int, nargs="+", default=[2000, 10000])
    t.add_argument("--iterations", type=int, default=5)
    t.add_argument("--json", default=None)
    d = sub.add_parser("dinosaur")
    d.add_argument("--figure", default=None)
    d.add_argument("--markdown", action="store_true", help="print docs/turntable-scan.md's table, not JSON")
    r = sub.add_parser("turn360")
    r.add_argument("seq")
    r.add_argument("--figure", default=None)
    r.add_argument("--trackers", nargs="+", default=["klt", "klt-blob", "mono", "mono-dark"],
                   choices=["klt", "klt-blob", "mono", "mono-dark", "mono-velocity", "mono-default"])
    r.add_argument("--min-span-deg", type=float, default=40.0,
                   help="shortest turn a track of the tuned trackers must span (8 frames of 5 deg)")
    r.add_argument("--no-guess", dest="guess", action="store_false",
                   help="camera known only (skip the run with the camera estimated)")
    args = ap.parse_args(argv)
    if args.what == "dinosaur":
        return dinosaur(args)
    if args.what == "turn360":
        return turn360(args)
    if args.what is None:
        args = t.parse_args([])
    rows = []
    for n in args.points:
        row = bench(n, args.iterations)
        rows.append(row)
        print(json.dumps(row), file=sys.stderr)
    print("| points | frames | observations | seen | engine s/iteration | scipy s/iteration | "
          "final RMS (σ): engine / scipy |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['points']} | {r['frames']} | {r['observations']} | {r['seen_fraction']:.2f} | "
              f"{r['engine_s_per_iteration']:.3g} | {r['scipy_s_per_iteration']:.3g} | "
              f"{r['engine_final_rms_sigma']:.4g} / {r['scipy_final_rms_sigma']:.4g} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
