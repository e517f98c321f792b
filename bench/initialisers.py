"""Factorisation starts versus the flat-plane start: LM iterations and final 3D error (issue 8).

    python bench/initialisers.py --seeds 5 > table.md

For the paper's sphere (96 points, all tracked), the sphere with partial tracks (``sphere-partial``:
points turning away are not seen, and 10 % of the rest dropped) and cube-lines (15 segments; and
``cube-partial``, 15 % of them dropped) presets, turntable and free motion, narrow (8 frames, 7-28 deg in all) and wide (> 60 deg)
sequences, zero and 0.5 px noise, every seed runs:

* ``plane, sfm``: :func:`reconstruct.scan.sfm.reconstruct` as the product runs it (flat start, depth
  check; more than 12 frames go through the incremental scheme of section 8.1). Points only.
* ``plane, batch``: the flat start (``initial_params("plane")``) and one LM over all frames with the
  depth check (:func:`reconstruct.scan.lines.reconstruct_segments`).
* each factorisation: ``initial_params(method)`` and one LM over all frames, no depth check.

Columns: runs usable of all; median LM iterations (for ``plane, sfm`` over all stages; for both
plane starts the iterations of the discarded depth-check branch are *not* counted); median probe
iterations of the factorisation starts (both mirror candidates, spent before the LM); median
3D RMS of the start and of the result after the best similarity; ``wrong``: usable runs that ended in a higher local minimum than the best method on
the same data (final cost more than 0.1 % above it).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from reconstruct.geometry.align import align_similarity
from reconstruct.scan.initialise import initial_params
from reconstruct.scan.inputs import build_model, segment_problem_inputs
from reconstruct.scan.lines import LineSfmOptions, reconstruct_segments
from reconstruct.geometry.rig import Camera
from reconstruct.scan.options import SfmOptions
from reconstruct.scan.sfm import reconstruct
from reconstruct.features.tracks import Segments, Tracks
from turntable_sim.presets import simulate

SIGMA_PX = 0.5
MAX_ITERATIONS = 100


# partial tracks: points turn away from the camera (the preset sees all) and 10 % more are dropped
PARTIAL = dict(visibility="normal", dropout=0.1)


def sim_case(kind: str, frames: int, step_deg: float, noise: float, seed: int):
    """(features, camera, true points indexed by track id, or for segments in model order)."""
    if kind.startswith("sphere"):
        sim = simulate("object", "szeliski93-sphere", tracks_only=True, frames=frames,
                       step_deg=step_deg, noise=noise, seed=seed,
                       **(PARTIAL if kind == "sphere-partial" else {}))
        t = sim.tracks
        features = Tracks(t[:, 0].astype(np.int64), t[:, 1].astype(np.int64), t[:, 2:4])
        truth = np.asarray(sim.truth["points"])
    else:
        sim = simulate("lines", "szeliski93-cube-lines", tracks_only=True, frames=frames,
                       step_deg=step_deg, noise=noise, seed=seed,
                       **(dict(dropout=0.15) if kind == "cube-partial" else {}))
        s = sim.segments
        features = Segments(s[:, 0].astype(np.int64), s[:, 1].astype(np.int64), s[:, 2:4], s[:, 4:6])
        truth = np.asarray(sim.truth["points"])[np.asarray(sim.truth["segments"])].reshape(-1, 3)
    K = np.asarray(sim.truth["K"])
    camera = Camera(K[0, 0], (K[0, 2], K[1, 2]), tuple(sim.truth["q_cam_table"]), tuple(sim.truth["t"]))
    return features, camera, truth


def err3d(points, truth) -> float:
    return float(align_similarity(points, truth).rms)


def cost(model, params) -> float:
    """``0.5 sum |r|^2`` of the whitened residuals (the engine's cost)."""
    return 0.5 * float(np.sum(model.evaluate(params, jacobians=False).residuals ** 2))


def run_sfm(features, camera, truth, mode):
    res = reconstruct(features, camera, SfmOptions(mode=mode, reject_sigma=None, sigma_px=SIGMA_PX))
    if not res.usable:
        return dict(usable=False, status=res.status)
    return dict(usable=True, iterations=res.iterations, probe=0, start=np.nan,
                final=err3d(res.points_xyz, truth[res.track_ids]), cost=cost(res.model, res.params),
                n=res.model.n_observations)


def run_batch(method, features, camera, truth, mode):
    inputs = (segment_problem_inputs(tracks=features, sigma_px=SIGMA_PX) if isinstance(features, Tracks)
              else segment_problem_inputs(segments=features, sigma_px=SIGMA_PX))
    motion = "turntable" if mode == "turntable" else "rigid"
    if isinstance(features, Tracks):
        truth = truth[inputs.track_ids]      # tracks seen once are not in the model
    init = initial_params(method, features, camera, build_model(inputs, motion, "p2"))
    if not init.usable:
        return dict(usable=False, status=init.status)
    res = reconstruct_segments(inputs, camera, LineSfmOptions(
        mode, depth_check=method == "plane", reject_sigma=None, max_iterations=MAX_ITERATIONS),
        start=init.params)
    if not res.usable:
        return dict(usable=False, status=res.status)
    return dict(usable=True, iterations=res.iterations, probe=init.probe_iterations,
                start=err3d(init.params.points, truth), final=err3d(res.params.points, truth),
                cost=cost(res.model, res.params), n=res.model.n_observations)


def methods_for(kind):
    common = ["plane, batch"]
    sphere = kind.startswith("sphere")
    factor = ["tomasi-kanade", "oliensis"] if sphere else ["quan-kanade", "oliensis"]
    return (["plane, sfm"] if sphere else []) + common + factor


def run_case(kind, mode, frames, step_deg, noise, seeds):
    rows = {m: [] for m in methods_for(kind)}
    for seed in range(seeds):
        features, camera, truth = sim_case(kind, frames, step_deg, noise, seed)
        for m in rows:
            if m == "plane, sfm":
                rows[m].append(run_sfm(features, camera, truth, mode))
            else:
                rows[m].append(run_batch("plane" if m == "plane, batch" else m, features, camera, truth, mode))
        best = min([r["cost"] for v in rows.values() for r in v[-1:] if r["usable"]], default=np.nan)
        for v in rows.values():
            v[-1]["best"] = best
    return rows


def fmt(x, digits=3):
    return "-" if not np.isfinite(x) else f"{x:.{digits}g}"


def table_rows(kind, mode, frames, step_deg, noise, rows):
    out = []
    for m, runs in rows.items():
        ok = [r for r in runs if r["usable"]]
        statuses = sorted({r.get("status", "") for r in runs if not r["usable"]})
        # a higher minimum: 0.1 % above the best cost on the same data, plus 1e-6 per observation
        # (an RMS of 1e-3 standard deviations: far above the LM tolerances at zero noise)
        wrong = sum(r["cost"] > 1.001 * r["best"] + 1e-6 * r["n"] for r in ok)
        med = (lambda key: float(np.median([r[key] for r in ok])) if ok else np.nan)
        out.append(f"| {kind} | {mode} | {frames} x {step_deg:g} = {frames * step_deg - step_deg:g} | "
                   f"{noise:g} | {m} | {len(ok)}/{len(runs)}{' (' + ', '.join(statuses) + ')' if statuses else ''} | "
                   f"{fmt(med('iterations'))} | {fmt(med('probe'))} | {fmt(med('start'))} | {fmt(med('final'))} | {wrong} |")
    return out


CASES = [  # kind, mode, frames, step_deg
    ("sphere", "turntable", 8, 1.0), ("sphere", "turntable", 8, 4.0),
    ("sphere", "turntable", 16, 5.0), ("sphere", "turntable", 24, 4.0), ("sphere", "turntable", 36, 5.0),
    ("sphere", "free", 8, 1.0), ("sphere", "free", 8, 4.0),
    ("sphere", "free", 16, 5.0), ("sphere", "free", 24, 4.0), ("sphere", "free", 36, 5.0),
    ("sphere-partial", "turntable", 8, 4.0), ("sphere-partial", "turntable", 16, 5.0),
    ("sphere-partial", "turntable", 36, 5.0),
    ("sphere-partial", "free", 8, 4.0), ("sphere-partial", "free", 16, 5.0),
    ("sphere-partial", "free", 36, 5.0),
    ("cube", "turntable", 8, 4.0), ("cube", "turntable", 16, 5.0),
    ("cube", "free", 8, 4.0), ("cube", "free", 16, 5.0),
    ("cube-partial", "turntable", 8, 4.0), ("cube-partial", "turntable", 16, 5.0),
    ("cube-partial", "free", 8, 4.0), ("cube-partial", "free", 16, 5.0),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.5])
    ap.add_argument("--scene", choices=("sphere", "sphere-partial", "cube", "cube-partial"),
                    nargs="+", default=["sphere", "sphere-partial", "cube", "cube-partial"])
    args = ap.parse_args(argv)
    print("| scene | motion | frames x step = total (deg) | noise (px) | start | usable | iterations "
          "| probe | start 3D RMS | final 3D RMS | wrong |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    t0 = time.time()
    for kind, mode, frames, step in CASES:
        if kind not in args.scene:
            continue
        for noise in args.noise:
            rows = run_case(kind, mode, frames, step, noise, args.seeds)
            print("\n".join(table_rows(kind, mode, frames, step, noise, rows)), flush=True)
    print(f"\n{args.seeds} seeds per row, {time.time() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
