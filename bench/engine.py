"""Benchmark of the LM engine: seconds per iteration of ``schur``, ``ceres`` and SciPy.

Synthetic turntable structure from motion (generated here in numpy, not by ``turntable_sim``): 36
frames 10 degrees apart, every point seen in 18 consecutive frames, camera 45 degrees above the
table, 0.5 px noise, sfm gauge masks; the start is the truth with 1-unit point noise and 0.3 degree
angle errors. Each (solver, size) runs in its own subprocess so that its peak resident memory can be
read; BLAS runs single-threaded (on this 2-core machine multi-threaded OpenBLAS made the
small-matrix products of the engine three times slower under load). Times are CPU seconds of the
process (``time.process_time``): the machine is shared, and with one thread CPU time is the
wall time of a quiet machine; the wall time is printed beside it.

Usage: ``python bench/engine.py`` (all sizes, writes the "Engine" section of docs/benchmarks.md),
``python bench/engine.py --sizes 2000 50000 --no-write``, or ``--one SOLVER N`` (one run, JSON).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from reconstruct.engine import SolveOptions, solve  # noqa: E402
from reconstruct.engine.layout import Layout  # noqa: E402
from reconstruct.geometry.model import TurntableModel, recommended_masks  # noqa: E402
from reconstruct.geometry.rotations import quat_from_matrix  # noqa: E402

SIZES = (2_000, 50_000, 250_000, 1_000_000)
N_FRAMES, WINDOW = 36, 18
ITERATIONS = {"schur": 5, "ceres": 3, "scipy": 5}
#: per-observation Python callbacks: beyond this the ceres solver takes minutes per iteration
CERES_MAX = 50_000
DOC = ROOT / "docs" / "benchmarks.md"
HEADING = "## Engine: seconds per LM iteration"


def make_problem(n_obs: int, seed: int = 0):
    """Synthetic turntable sfm problem with about ``n_obs`` observations: (model, start)."""
    rng = np.random.default_rng(seed)
    n_points = max(n_obs // WINDOW, 4)
    xyz = rng.uniform(-50.0, 50.0, (n_points, 3))
    first = rng.integers(0, N_FRAMES, n_points)
    ipoint = np.repeat(np.arange(n_points), WINDOW)
    iframe = ((first[:, None] + np.arange(WINDOW)[None, :]) % N_FRAMES).ravel()
    tilt = np.radians(135.0)
    R_cam_table = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    kw = dict(n_points=n_points, n_frames=N_FRAMES)
    blank = TurntableModel(ipoint, iframe, np.zeros((ipoint.size, 2)), **kw)
    truth = blank.initial_params(xyz, theta=np.radians(10.0 * np.arange(N_FRAMES)),
                                 q_cam_table=quat_from_matrix(R_cam_table), t=[0.0, 0.0, 400.0],
                                 f=800.0, pp=[320.0, 240.0])
    uv = blank.project(truth) + rng.normal(0.0, 0.5, (ipoint.size, 2))
    pa, fa, ga = recommended_masks(TurntableModel(ipoint, iframe, uv, sigma_px=0.5, **kw), "sfm")
    model = TurntableModel(ipoint, iframe, uv, sigma_px=0.5, point_active=pa, frame_active=fa,
                                global_active=ga, **kw)
    x0 = truth.copy()
    x0.points[pa] += rng.normal(0.0, 1.0, int(pa.sum()))
    x0.frames[1:, 0] += np.radians(0.3) * rng.standard_normal(N_FRAMES - 1)
    return model, x0


def _engine(solver: str, model, x0) -> dict:
    opts = SolveOptions(solver=solver, max_iterations=ITERATIONS[solver], reject_sigma=None,
                        function_tolerance=0.0, gradient_tolerance=0.0, parameter_tolerance=0.0)
    t, c = time.perf_counter(), time.process_time()
    res = solve(model, x0, opts)
    return {"wall": time.perf_counter() - t, "seconds": time.process_time() - c, "iterations": res.iterations,
            "cost0": res.initial_cost, "cost": res.cost, "stats": res.stats}


def _scipy(model, x0) -> dict:
    """``scipy.optimize.least_squares`` (trf, explicit sparse Jacobian, x_scale='jac') on the active
    tangent coordinates; the quaternion is a tangent offset from the start and its Jacobian is taken
    with the plus-Jacobian at the current value (exact at the start; for timing)."""
    import scipy.sparse as sp
    from scipy.optimize import least_squares

    lay = Layout(model)
    n, k = model.n_observations, model.residual_dim
    p_act = lay.point.t_active[: lay.n_points]
    n_p = int(p_act.sum())
    col_p = np.full(p_act.shape, -1)
    col_p[p_act] = np.arange(n_p)
    col_c = np.full(lay.n_c, -1)
    col_c[lay.c_active] = n_p + np.arange(lay.c_active.size)
    n_x = n_p + lay.c_active.size

    def params(z):
        dp = np.zeros(p_act.shape)
        dp[p_act] = z[:n_p]
        dc = np.zeros(lay.n_c)
        dc[lay.c_active] = z[n_p:]
        return lay.plus(x0, dp, dc)

    def fun(z):
        return model.evaluate(params(z), jacobians=False).residuals.ravel()

    cols = np.concatenate([col_p[model.ipoint],
                           col_c[model.iframe[:, None] * lay.ft + np.arange(lay.ft)],
                           np.broadcast_to(col_c[lay.nfft:], (n, lay.gt))], axis=1)   # (N, m)
    keep = cols >= 0

    def jac(z):
        x = params(z)
        ev = model.evaluate(x)
        T = lay.glob.global_tangent_map(x.globals_, lay.g_cols)
        J = np.concatenate([ev.J_point, ev.J_frame, ev.J_global @ T], axis=2)          # (N, k, m)
        rows = np.broadcast_to(np.arange(n * k).reshape(n, k, 1), J.shape)
        mask = np.broadcast_to(keep[:, None, :], J.shape)
        c = np.broadcast_to(cols[:, None, :], J.shape)
        return sp.csr_matrix((J[mask], (rows[mask], c[mask])), shape=(n * k, n_x))

    t, c = time.perf_counter(), time.process_time()
    out = least_squares(fun, np.zeros(n_x), jac=jac, method="trf", x_scale="jac", ftol=1e-15, xtol=None,
                        gtol=None, max_nfev=ITERATIONS["scipy"] + 1, tr_solver="lsmr")
    wall, seconds = time.perf_counter() - t, time.process_time() - c
    return {"wall": wall, "seconds": seconds, "iterations": int(out.njev), "cost0": 0.5 * float(np.sum(fun(np.zeros(n_x)) ** 2)),
            "cost": float(out.cost), "stats": {}}


# -- a long sequence: several turns at several camera heights ----------------------------------------

#: frames per turn (3 degrees apart), camera heights (one per turn, cycling), and each point's
#: window: seen in ``SEQ_WINDOW`` consecutive frames of one turn and at the same angles in the next
SEQ_PER_TURN, SEQ_HEIGHTS, SEQ_WINDOW, SEQ_NEW_POINTS = 120, 6, 10, 6


def make_sequence(n_frames: int, seed: int = 0):
    """Free-motion (rigid) sfm sequence of ``n_frames`` frames: turns of ``SEQ_PER_TURN`` frames,
    the camera 10 degrees higher each turn (cycling over ``SEQ_HEIGHTS``); ``SEQ_NEW_POINTS`` points
    start at every frame, each seen in ``SEQ_WINDOW`` frames of its turn and of the next, so turns are
    tied together. 0.5 px noise; the start is the truth with 1-unit point and 0.3-degree, 0.5-unit
    pose errors. ``6 (n_frames - 1) - 1`` active pose coordinates. Returns (model, start)."""
    from reconstruct.geometry.rotations import quat_from_rotvec, quat_multiply

    rng = np.random.default_rng(seed)
    j = np.arange(n_frames)
    turn, step = j // SEQ_PER_TURN, j % SEQ_PER_TURN
    theta = np.radians(360.0 / SEQ_PER_TURN) * step
    height = np.radians(10.0) * (turn % SEQ_HEIGHTS)
    Rz = np.zeros((n_frames, 3, 3))
    Rz[:, 0, 0] = Rz[:, 1, 1] = np.cos(theta)
    Rz[:, 0, 1], Rz[:, 1, 0] = -np.sin(theta), np.sin(theta)
    Rz[:, 2, 2] = 1.0
    Rx = np.zeros((n_frames, 3, 3))
    Rx[:, 0, 0] = 1.0
    Rx[:, 1, 1] = Rx[:, 2, 2] = np.cos(height)
    Rx[:, 1, 2], Rx[:, 2, 1] = -np.sin(height), np.sin(height)
    q_j = quat_from_matrix(Rx @ Rz)
    t_j = np.zeros((n_frames, 3))
    starts = np.repeat(j, SEQ_NEW_POINTS)
    n_points = starts.size
    offsets = np.arange(SEQ_WINDOW)
    same = (starts // SEQ_PER_TURN)[:, None] * SEQ_PER_TURN + (starts[:, None] + offsets) % SEQ_PER_TURN
    frames = np.concatenate([same, same + SEQ_PER_TURN], axis=1)
    ipoint = np.repeat(np.arange(n_points), frames.shape[1])
    iframe = frames.ravel()
    keep = iframe < n_frames
    ipoint, iframe = ipoint[keep], iframe[keep]
    tilt = np.radians(135.0)
    R_cam_table = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    kw = dict(n_points=n_points, n_frames=n_frames, motion="rigid")
    blank = TurntableModel(ipoint, iframe, np.zeros((ipoint.size, 2)), **kw)
    truth = blank.initial_params(rng.uniform(-50.0, 50.0, (n_points, 3)), q_j=q_j, t_j=t_j,
                                 q_cam_table=quat_from_matrix(R_cam_table), t=[0.0, 0.0, 400.0],
                                 f=800.0, pp=[320.0, 240.0])
    uv = blank.project(truth) + rng.normal(0.0, 0.5, (ipoint.size, 2))
    plain = TurntableModel(ipoint, iframe, uv, sigma_px=0.5, **kw)
    pa, fa, ga = recommended_masks(plain, "sfm", truth)
    model = TurntableModel(ipoint, iframe, uv, sigma_px=0.5, point_active=pa, frame_active=fa,
                           global_active=ga, **kw)
    x0 = truth.copy()
    x0.points[pa] += rng.normal(0.0, 1.0, int(pa.sum()))
    q_sl, t_sl = model.block("q_j")[1], model.block("t_j")[1]
    turn_err = quat_from_rotvec(np.radians(0.3) * rng.standard_normal((n_frames, 3)))
    x0.frames[1:, q_sl] = quat_multiply(turn_err, x0.frames[:, q_sl])[1:]
    x0.frames[1:, t_sl] += np.where(fa[1:, t_sl], rng.normal(0.0, 0.5, (n_frames - 1, 3)), 0.0)
    return model, x0


def _sequence_run(linear_solver: str, n_frames: int) -> dict:
    model, x0 = make_sequence(n_frames)
    opts = SolveOptions(solver="schur", linear_solver=linear_solver, max_iterations=ITERATIONS["schur"],
                        reject_sigma=None, function_tolerance=0.0, gradient_tolerance=0.0,
                        parameter_tolerance=0.0)
    t, c = time.perf_counter(), time.process_time()
    res = solve(model, x0, opts)
    lay = Layout(model)
    return {"wall": time.perf_counter() - t, "seconds": time.process_time() - c, "iterations": res.iterations,
            "cost0": res.initial_cost, "cost": res.cost, "stats": res.stats, "n_frames": n_frames,
            "n_pose": int(lay.c_active.size), "n_obs": model.n_observations, "n_points": model.n_points,
            "x": np.concatenate([res.params.frames.ravel(), res.params.points.ravel()])}


# -- the pycolmap comparison -------------------------------------------------------------------------

COLMAP_SIZES = (2_400, 48_000, 240_000, 1_000_000)
#: pycolmap's synthetic dataset: 50 images of one SIMPLE_PINHOLE camera, every point in all of them
COLMAP_FRAMES = 50
COLMAP_ITERATIONS = 5
#: BAL's camera looks down -z with y up; COLMAP's down +z with y down: the same camera turned by
#: 180 degrees about its x axis
FLIP_YZ = np.diag([1.0, -1.0, -1.0])


def colmap_dataset(n_obs: int, seed: int = 0):
    """pycolmap's synthetic reconstruction with ``n_obs`` observations (``n_obs / 50`` points seen
    by all 50 images), then 0.5 px image noise and perturbed poses and points (0.2 units, 0.5
    degrees, 0.05 units: 5 LM iterations are all still far above the noise floor, so neither
    solver stops early on an exactly unchanged cost)."""
    import pycolmap

    pycolmap.set_random_seed(seed)
    opt = pycolmap.SyntheticDatasetOptions()
    opt.num_rigs, opt.num_cameras_per_rig, opt.num_frames_per_rig = 1, 1, COLMAP_FRAMES
    opt.num_points3D = max(n_obs // COLMAP_FRAMES, 4)
    opt.num_points2D_without_point3D = 0
    opt.camera_model_id = pycolmap.CameraModelId.SIMPLE_PINHOLE
    opt.camera_params = [1280.0, 512.0, 384.0]
    rec = pycolmap.synthesize_dataset(opt)
    noise = pycolmap.SyntheticNoiseOptions()
    noise.point2D_stddev, noise.point3D_stddev = 0.5, 0.2
    noise.rig_from_world_rotation_stddev, noise.rig_from_world_translation_stddev = 0.5, 0.05
    pycolmap.synthesize_noise(noise, rec)
    return rec


def write_bal(rec, path: Path) -> None:
    """Write a pycolmap reconstruction as a BAL file: images in id order, points in id order,
    observations sorted by point; BAL coordinates are centred with y up, intrinsics ``(f, 0, 0)``."""
    from scipy.spatial.transform import Rotation

    image_ids, point_ids = sorted(rec.images), sorted(rec.points3D)
    cam_of = {i: c for c, i in enumerate(image_ids)}
    pt_of = {i: c for c, i in enumerate(point_ids)}
    obs = []
    for img_id in image_ids:
        image = rec.images[img_id]
        f, cx, cy = image.camera.params
        for p2 in image.points2D:
            if p2.has_point3D():
                x, y = p2.xy
                obs.append((pt_of[p2.point3D_id], cam_of[img_id], x - cx, cy - y))
    obs.sort(key=lambda o: (o[0], o[1]))
    lines = [f"{len(image_ids)} {len(point_ids)} {len(obs)}"]
    lines += [f"{c} {p} {u:.17g} {v:.17g}" for p, c, u, v in obs]
    for img_id in image_ids:
        pose = rec.images[img_id].cam_from_world()
        R = FLIP_YZ @ pose.rotation.matrix()
        t = FLIP_YZ @ pose.translation
        f = rec.images[img_id].camera.params[0]
        lines += [f"{v:.17g}" for v in (*Rotation.from_matrix(R).as_rotvec(), *t, f, 0.0, 0.0)]
    for pid in point_ids:
        lines += [f"{v:.17g}" for v in rec.points3D[pid].xyz]
    path.write_text("\n".join(lines) + "\n")


def _colmap_run(folder: Path) -> dict:
    """pycolmap's Ceres bundle adjustment of ``folder``'s model: poses and points free except the
    first two images' poses (the gauge), intrinsics fixed, SPARSE_SCHUR, one thread, 5 iterations."""
    import pycolmap

    rec = pycolmap.Reconstruction(str(folder))
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = opts.refine_extra_params = opts.refine_principal_point = False
    opts.print_summary = False
    opts.ceres.auto_select_solver_type = False
    so = opts.ceres.solver_options
    so.linear_solver_type = type(so.linear_solver_type).SPARSE_SCHUR
    so.num_threads, so.max_num_iterations = 1, COLMAP_ITERATIONS
    so.function_tolerance = so.gradient_tolerance = so.parameter_tolerance = 0.0
    config = pycolmap.BundleAdjustmentConfig()
    image_ids = sorted(rec.images)
    for img_id in image_ids:
        config.add_image(img_id)
    for img_id in image_ids[:2]:
        config.set_constant_rig_from_world_pose(rec.images[img_id].frame_id)
    t, c = time.perf_counter(), time.process_time()
    summary = pycolmap.create_default_bundle_adjuster(opts, config, rec).solve().ceres_summary
    wall, seconds = time.perf_counter() - t, time.process_time() - c
    # per iteration over the 5 LM iterations asked for: the final costs agree with schur's after
    # its 5 to rounding, while Ceres' summary counts 6 steps (successful + unsuccessful)
    return {"wall": wall, "seconds": seconds, "cost0": summary.initial_cost, "cost": summary.final_cost,
            "iterations": COLMAP_ITERATIONS,
            "stats": {"ceres_steps": summary.num_successful_steps + summary.num_unsuccessful_steps},
            "n_obs": rec.compute_num_observations(), "n_points": rec.num_points3D()}


def bal_gauge_problem(path: Path):
    """The BAL file as the engine solves it against pycolmap: intrinsics fixed, the first two
    cameras fixed (pycolmap's gauge), points free."""
    from reconstruct.engine.bal import BALProblem, read_bal

    problem, x0 = read_bal(path)
    active = np.ones((problem.n_frames, 9), bool)
    active[:, 6:] = False
    active[:2] = False
    problem = BALProblem(problem.iframe, problem.ipoint, problem.uv, problem.n_frames, problem.n_points,
                         frame_active=active)
    return problem, x0


def _schur_bal_run(folder: Path) -> dict:
    problem, x0 = bal_gauge_problem(folder / "problem.bal")
    opts = SolveOptions(solver="schur", max_iterations=COLMAP_ITERATIONS, reject_sigma=None,
                        function_tolerance=0.0, gradient_tolerance=0.0, parameter_tolerance=0.0)
    t, c = time.perf_counter(), time.process_time()
    res = solve(problem, x0, opts)
    return {"wall": time.perf_counter() - t, "seconds": time.process_time() - c, "iterations": res.iterations,
            "cost0": res.initial_cost, "cost": res.cost, "stats": {}, "n_obs": problem.n_observations,
            "n_points": problem.n_points}


def run_one(solver: str, n: int, folder: str | None = None) -> dict:
    """One timed solve: ``schur``/``ceres``/``scipy`` on the turntable bench problem of ``n``
    observations, ``colmap``/``schur-bal`` on the pycolmap dataset in ``folder``, or
    ``sequence-LINEAR_SOLVER`` on the sequence of ``n`` frames."""
    if solver in ("colmap", "schur-bal"):
        out = _colmap_run(Path(folder)) if solver == "colmap" else _schur_bal_run(Path(folder))
    elif solver.startswith("sequence-"):
        out = _sequence_run(solver[len("sequence-"):], n)
        out.pop("x")
    else:
        model, x0 = make_problem(n)
        out = _scipy(model, x0) if solver == "scipy" else _engine(solver, model, x0)
        out.update(n_obs=model.n_observations, n_points=model.n_points)
    out.update(solver=solver, peak_mb=peak_mb())
    return out


def peak_mb() -> float:
    """This process's peak resident memory: ``VmHWM`` (that of its own image; ``ru_maxrss`` carries
    the parent's resident size across fork and exec: the pycolmap dataset the parent made showed up
    in every child), or ``ru_maxrss`` where /proc is absent."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_isolated(solver: str, n: int, folder: Path | None = None) -> dict:
    """One run in a fresh process (so that its peak resident memory is its own)."""
    cmd = [sys.executable, __file__, "--one", solver, str(n)] + ([str(folder)] if folder else [])
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{solver} at {n}: {proc.stderr.strip().splitlines()[-1:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_interleaved(solvers: list[str], n: int, repeats: int, folder: Path | None = None) -> dict[str, dict]:
    """Best (least CPU time) of ``repeats`` runs per solver, the solvers taking turns: on a shared
    machine the minimum is the least disturbed measurement, and turns expose every solver to the
    same spells of load (three runs of one solver, then three of the other, once gave ratios
    from 1.29 to 1.61 at 250k on the same code)."""
    best = {}
    for _ in range(repeats):
        for solver in solvers:
            r = run_isolated(solver, n, folder)
            if solver not in best or r["seconds"] < best[solver]["seconds"]:
                best[solver] = r
    for r in best.values():
        r["repeats"] = repeats
    return best


def per_it(r: dict, key: str = "seconds") -> float:
    return r[key] / max(r["iterations"], 1)


def table(rows: list[dict]) -> str:
    by = {(r["solver"], r["n_target"]): r for r in rows}
    sizes = sorted({r["n_target"] for r in rows})
    lines = ["| observations | points | schur s/it | schur us/obs/it | ceres s/it | scipy s/it | "
             "scipy / schur | ceres / schur | peak MB schur / ceres / scipy | cost left, schur / scipy |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]

    for n in sizes:
        s, c, q = by.get(("schur", n)), by.get(("ceres", n)), by.get(("scipy", n))
        ts, tc, tq = (per_it(r) if r else None for r in (s, c, q))
        fmt = lambda v: f"{v:.3g}" if v is not None else "skipped"
        ratio = lambda a, b: f"{a / b:.2f}" if a is not None and b is not None else "-"
        mem = " / ".join(f"{r['peak_mb']:.0f}" if r else "-" for r in (s, c, q))
        lines.append(f"| {s['n_obs']:,} | {s['n_points']:,} | {fmt(ts)} | {1e6 * ts / s['n_obs']:.2f} | "
                     f"{fmt(tc) if n <= CERES_MAX else 'skipped (> 1 min/it)'} | {fmt(tq)} | "
                     f"{ratio(tq, ts)} | {ratio(tc, ts)} | {mem} | "
                     f"{s['cost'] / s['cost0']:.3f} / {q['cost'] / q['cost0']:.3f} |" if q else "- |")
    return "\n".join(lines)


def colmap_table(rows: list[tuple[dict, dict]]) -> str:
    lines = ["| observations | points | schur CPU s/it | pycolmap CPU s/it | **ratio CPU** | schur wall s/it | "
             "pycolmap wall s/it | ratio wall | peak MB schur / pycolmap | **ratio memory** | "
             "iterations schur / pycolmap (Ceres' steps) | final cost, schur / pycolmap - 1 |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s, c in rows:
        lines.append(f"| {s['n_obs']:,} | {s['n_points']:,} | {per_it(s):.4g} | {per_it(c):.4g} | "
                     f"**{per_it(s) / per_it(c):.2f}** | {per_it(s, 'wall'):.4g} | {per_it(c, 'wall'):.4g} | "
                     f"{per_it(s, 'wall') / per_it(c, 'wall'):.2f} | {s['peak_mb']:.0f} / {c['peak_mb']:.0f} | "
                     f"**{s['peak_mb'] / c['peak_mb']:.2f}** | {s['iterations']} / {c['iterations']} "
                     f"({c['stats']['ceres_steps']}) | "
                     f"{s['cost'] / c['cost'] - 1:.1e} |")
    return "\n".join(lines)


def sequence_table(rows: list[dict]) -> str:
    lines = ["| frames | active pose coordinates | observations | linear solver | CPU s/it | wall s/it | "
             "peak MB | CG iterations per solve | final cost |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        cg = r["stats"].get("cg_iterations")
        cg = f"{cg / r['stats']['cg_solves']:.0f}" if cg else "-"
        lines.append(f"| {r['n_frames']:,} | {r['n_pose']:,} | {r['n_obs']:,} | "
                     f"{r['solver'][len('sequence-'):]} | {per_it(r):.3g} | {per_it(r, 'wall'):.3g} | "
                     f"{r['peak_mb']:.0f} | {cg} | {r['cost']:.10g} |")
    return "\n".join(lines)


def colmap_rows(sizes: list[int], repeats: int) -> list[tuple[dict, dict]] | None:
    """pycolmap against ``schur`` on pycolmap's synthetic data, written as BAL, at each size (the
    data made once per size, the solvers taking turns); None where pycolmap is not installed."""
    try:
        import pycolmap  # noqa: F401
    except ImportError:
        print("bench/engine.py: pycolmap is not installed (pip install '.[bench]'): the comparison "
              "with pycolmap is skipped", file=sys.stderr)
        return None
    rows = []
    for n in sizes:
        with tempfile.TemporaryDirectory(prefix="bench-colmap-") as tmp:
            folder = Path(tmp)
            rec = colmap_dataset(n)
            rec.write_binary(str(folder))
            write_bal(rec, folder / "problem.bal")
            del rec
            best = run_interleaved(["schur-bal", "colmap"], n, repeats if n < 1_000_000 else 2, folder)
        s, c = best["schur-bal"], best["colmap"]
        rows.append((s, c))
        print(f"colmap N={s['n_obs']:>9,} schur {per_it(s):.4f} / pycolmap {per_it(c):.4f} CPU s/it = "
              f"{per_it(s) / per_it(c):.2f}x (wall {per_it(s, 'wall'):.4f} / {per_it(c, 'wall'):.4f}), "
              f"peak {s['peak_mb']:.0f} / {c['peak_mb']:.0f} MB, cost {s['cost']:.10g} / {c['cost']:.10g}",
              flush=True)
    return rows


def sequence_rows(frames: list[int]) -> list[dict]:
    """The long sequence with each linear solver (dense only while ``S`` fits: 1000 frames = 48 MB)."""
    rows = []
    for n in frames:
        for linear_solver in (["dense_schur"] if n <= 1000 else []) + ["sparse_schur", "iterative_schur"]:
            r = run_isolated(f"sequence-{linear_solver}", n)
            rows.append(r)
            print(f"sequence {n} frames {linear_solver:16s} {per_it(r):.3f} CPU s/it (wall {per_it(r, 'wall'):.3f}), "
                  f"peak {r['peak_mb']:.0f} MB, cost {r['cost0']:.6g} -> {r['cost']:.10g} {r['stats']}", flush=True)
    return rows


def turntable_rows(sizes: list[int], repeats: int) -> list[dict]:
    rows = []
    for n in sizes:
        solvers = [s for s in ("schur", "ceres", "scipy") if s != "ceres" or n <= CERES_MAX]
        best = run_interleaved(solvers, n, repeats if n < 1_000_000 else 1)
        for solver in solvers:
            r = best[solver]
            r["n_target"] = n
            rows.append(r)
            print(f"{solver:6s} N={r['n_obs']:>9,} {per_it(r):8.3f} CPU s/it (wall {per_it(r, 'wall'):.3f}) "
                  f"({r['iterations']} it, cost {r['cost0']:.4g} -> {r['cost']:.4g}, peak {r['peak_mb']:.0f} MB) "
                  f"{r['stats'] or ''}", flush=True)
    return rows


def write_section(text: str) -> None:
    """Replace (or append) the engine section of docs/benchmarks.md atomically."""
    old = DOC.read_text() if DOC.exists() else "# Benchmarks\n"
    start = old.find(HEADING)
    if start < 0:
        new = old.rstrip("\n") + "\n\n" + text + "\n"
    else:
        nxt = old.find("\n## ", start + len(HEADING))
        new = old[:start] + text + ("\n" + old[nxt + 1:] if nxt >= 0 else "\n")
    fd, tmp = tempfile.mkstemp(dir=DOC.parent, prefix=".benchmarks.", suffix=".md")
    with os.fdopen(fd, "w") as fh:
        fh.write(new)
    os.replace(tmp, DOC)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="turntable bench sizes")
    ap.add_argument("--colmap-sizes", type=int, nargs="+", default=list(COLMAP_SIZES))
    ap.add_argument("--sequence-frames", type=int, nargs="+", default=[600, 5000])
    ap.add_argument("--only", choices=("colmap", "turntable", "sequence"), nargs="+",
                    help="run only these parts (then docs/benchmarks.md is not written)")
    ap.add_argument("--no-write", action="store_true", help="print only, do not update docs/benchmarks.md")
    ap.add_argument("--repeats", type=int, default=5, help="runs per (solver, size) below 1M, best kept")
    ap.add_argument("--one", nargs="+", metavar="ARG", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(args.one[0], int(args.one[1]), *args.one[2:])))
        return 0
    parts = set(args.only or ("colmap", "turntable", "sequence"))
    start_load, started = os.getloadavg()[0], time.strftime("%Y-%m-%d %H:%M")
    try:
        colmap = colmap_rows(args.colmap_sizes, min(args.repeats, 3)) if "colmap" in parts else None
        turntable = turntable_rows(args.sizes, args.repeats) if "turntable" in parts else None
        sequence = sequence_rows(args.sequence_frames) if "sequence" in parts else None
    except RuntimeError as err:
        print(f"bench/engine.py: {err}", file=sys.stderr)
        return 1
    for rows, fmt in ((colmap, colmap_table), (turntable, table), (sequence, sequence_table)):
        if rows:
            print(fmt(rows))
    if args.no_write or args.only:
        return 0
    load = f"load average {start_load:.1f} at the start, {os.getloadavg()[0]:.1f} at the end (`uptime`)"
    colmap_text = (colmap_table(colmap) if colmap else
                   "Skipped: pycolmap is not installed (`pip install '.[bench]'`).")
    write_section(
        f"{HEADING}\n\nWritten by `bench/engine.py` (started {started} UTC, ended "
        f"{time.strftime('%H:%M')}; 2 cores shared by about 8 engineers, {load}; BLAS single-threaded). "
        "CPU seconds are the process's (`time.process_time`), which on a quiet machine equal wall "
        "seconds; under this load wall times are several times longer and noisy, so the ratios to "
        "read are the CPU ones. Each run is its own process (peak MB is its maximum resident set: "
        "problem + solver).\n\n"
        "### Against pycolmap (C++ Ceres)\n\n"
        f"pycolmap's synthetic dataset ({COLMAP_FRAMES} images of one SIMPLE_PINHOLE camera, every "
        "point seen in all of them; 0.5 px image noise, poses and points perturbed), written as a BAL "
        "file and solved by `reconstruct.engine.bal` + `schur` with intrinsics fixed and the first two "
        "cameras fixed (the gauge), and by pycolmap 4.2.1's bundle adjuster on the same model with "
        "the same gauge (Ceres SPARSE_SCHUR, 1 thread); "
        f"{COLMAP_ITERATIONS} LM iterations each, tolerances 0, seconds per iteration over those "
        f"{COLMAP_ITERATIONS} for both (Ceres' summary counts one step more; the final costs "
        "show both made the same iterations). Best of 3 turns below 1M "
        "observations, of 2 at 1M. Ratio = schur / pycolmap (below 1: schur faster). The engine "
        "follows Ceres step for step: the final costs agree to rounding.\n\n"
        f"{colmap_text}\n\n"
        "### Turntable sfm, against SciPy and the ceres adapter\n\n"
        "Synthetic turntable sfm: 36 frames, each point in 18 of them; "
        f"{ITERATIONS['schur']} schur / {ITERATIONS['ceres']} ceres / {ITERATIONS['scipy']} SciPy "
        "iterations from a perturbed start; SciPy is `least_squares(method='trf', x_scale='jac')` "
        "with an explicit sparse Jacobian (lsmr), per Jacobian evaluation. "
        f"Best of {args.repeats} runs below 1M observations (one at 1M), the solvers taking turns. "
        "'Cost left' is final / initial cost after the iterations timed: SciPy's inexact (lsmr) "
        "steps are cheaper but make far less progress per iteration (schur reaches the noise floor, "
        f"about N, in 3-5).\n\n{table(turntable)}\n\n"
        "### A long sequence: the sparse and iterative reduced solvers\n\n"
        f"Free-motion (rigid) sfm: turns of {SEQ_PER_TURN} frames at {SEQ_HEIGHTS} camera heights "
        f"(cycling), each point seen in {SEQ_WINDOW} frames of its turn and of the next; "
        f"{ITERATIONS['schur']} iterations, one run each. `dense_schur` runs only up to 1,000 frames "
        f"(its reduced matrix at {max(r['n_frames'] for r in sequence):,} frames: "
        f"{8e-9 * max(r['n_pose'] for r in sequence) ** 2:.1f} GB); where it runs the three agree "
        "(final costs).\n\n"
        f"{sequence_table(sequence)}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
