"""The synthetic experiments of Szeliski & Kang (1993), figures 9-11, on ``szeliski93-sphere``.

96 points on a sphere of diameter 100, camera 45° above the table, about 90 px across, all points
tracked; every run starts from the paper's flat initialisation. As in the paper the motion is
estimated free (a rotation and a translation per frame, camera known); the turntable mode (one
angle per frame) is run beside it. Errors are RMS over the points, 3D after the best similarity
(and for figure 9a affine and projective) transform to the truth, averaged (RMS) over seeds.

    .venv/bin/python bench/sphere_experiments.py --seeds 5 --figures docs/images --table out.md

Writes ``scan_sphere_fig9.png``, ``scan_sphere_fig10.png``, ``scan_sphere_fig11.png`` and a markdown
table (final error, the Cramér-Rao bound from the Fisher information at the truth, iterations).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from reconstruct.geometry.rig import Camera  # noqa: E402
from reconstruct.scan.options import SfmOptions  # noqa: E402
from reconstruct.scan.sfm import reconstruct  # noqa: E402
from reconstruct.features.tracks import Tracks  # noqa: E402
from robustness import predicted_rms  # noqa: E402  (bench/robustness.py, beside this script)
from turntable_sim.presets import simulate  # noqa: E402

SIGMAS = (0.0, 0.5, 1.0, 2.0)
STEPS = (1.0, 2.0, 4.0, 8.0)
FRAMES = (5, 8, 16, 32)


def run_case(mode, sigma, step, frames, seed, preset="szeliski93-sphere", metrics=("similarity",),
             angle_start="flat"):
    """One reconstruction, from the paper's flat start unless ``angle_start`` says otherwise
    (``SfmOptions.angle_start``): ``(history, result json)``. A result that
    converged but is not usable (``ambiguous``, ``uncertain``, ...) is kept: its status is in the
    json and the table counts it."""
    sim = simulate("object", preset, tracks_only=True, noise=sigma, step_deg=step, frames=frames,
                   seed=seed)
    t, T = sim.tracks, sim.truth
    K = np.array(T["K"])
    camera = Camera(K[0, 0], (K[0, 2], K[1, 2]), tuple(T["q_cam_table"]), tuple(T["t"]),
                    image_size=tuple(T["image_size"]), source="truth")
    tracks = Tracks(t[:, 0].astype(np.int64), t[:, 1].astype(np.int64), t[:, 2:4])
    res = reconstruct(tracks, camera, SfmOptions(mode=mode, reject_sigma=None, batch_max_frames=64,
                                                 max_iterations=100, truth_metrics=metrics,
                                                 angle_start=angle_start, sigma_px=max(sigma, 0.05)),
                      truth_points=np.array(T["points"]))
    if res.model is None:
        raise RuntimeError(f"{mode} sigma {sigma} step {step} frames {frames} seed {seed}: {res.message}")
    js = res.to_json()
    js["bound"] = predicted_rms(res, T, sigma) if sigma > 0 else 0.0
    return res.history, js


def curve(histories, key):
    """RMS over seeds of ``key`` against iteration, the last value held after convergence."""
    n = max(h[-1]["iteration"] for h in histories) + 1
    out = np.zeros((len(histories), n))
    for r, h in enumerate(histories):
        last = {}
        for e in h:
            last[e["iteration"]] = e[key]           # the kept branch's value at that iteration
        vals = np.array([last.get(i, np.nan) for i in range(n)])
        for i in range(1, n):                       # hold the final value
            if np.isnan(vals[i]):
                vals[i] = vals[i - 1]
        out[r] = vals
    return np.sqrt(np.mean(out ** 2, axis=0))


def iterations_to(histories, key, fraction=0.05):
    """Median over seeds of the first iteration whose ``key`` is within ``fraction`` (relative) or
    0.01 (absolute) of its final value."""
    its = []
    for h in histories:
        final = h[-1][key]
        for e in h:
            if abs(e[key] - final) <= max(fraction * final, 0.01):
                its.append(e["iteration"])
                break
    return float(np.median(its))


def accepted_steps(history) -> int:
    """LM steps that lowered the cost and were taken, over all stages of one run: entries whose
    iteration number advanced and that the engine marks ``accepted`` (a continuation's first entry
    repeats its start and is not counted)."""
    return sum(1 for prev, e in zip(history, history[1:])
               if e["iteration"] > prev["iteration"] and e["accepted"])


def sweep(args):
    """Noise at 1° (figure 9b), steps at 0.5 px (figure 10a, beside the Cramér-Rao bound) and
    frame counts at 1° and 0.5 px (figure 10b), for free and turntable motion."""
    keys = []
    for mode in ("free", "turntable"):
        keys += [(mode, sigma, 1.0, 8) for sigma in SIGMAS]
        keys += [(mode, 0.5, step, 8) for step in STEPS if step != 1.0]
        keys += [(mode, 0.5, 1.0, frames) for frames in FRAMES if frames != 8]
    cases = {}
    for i, key in enumerate(keys):
        mode, sigma, step, frames = key
        runs = [run_case(mode, sigma, step, frames, seed, angle_start=args.angle_start)
                for seed in range(args.seeds)]
        cases[key] = runs
        print(f"[{i + 1}/{len(keys)}] {key}: err3d "
              f"{np.sqrt(np.mean([r[1]['err3d']['similarity'] ** 2 for r in runs])):.3g}", file=sys.stderr)
    return cases


def table(cases) -> str:
    rows = ["| motion | σ px | Δθ | N | 3D RMS after similarity | Cramér–Rao bound | final RMS px | "
            "iterations (median; to 5 % of final 3D error) | accepted steps (median) | usable |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for (mode, sigma, step, frames), runs in cases.items():
        err = np.sqrt(np.mean([r[1]["err3d"]["similarity"] ** 2 for r in runs]))
        rms = np.mean([r[1]["rms_px"] for r in runs])
        its = np.median([r[1]["iterations"] for r in runs])
        to5 = iterations_to([r[0] for r in runs], "err3d_similarity")
        accepted = np.median([accepted_steps(r[0]) for r in runs])
        crb = np.sqrt(np.mean([r[1]["bound"] ** 2 for r in runs]))
        flagged = sorted({r[1]["status"] for r in runs} - {"ok"})
        usable = sum(r[1]["usable"] for r in runs)
        rows.append(f"| {mode} | {sigma:g} | {step:g}° | {frames} | {err:.3g} | "
                    f"{crb:.3g} | {rms:.3g} | {its:g} ({to5:g}) | {accepted:g} | {usable}/{len(runs)}"
                    + (f" ({', '.join(flagged)})" if flagged else "") + " |")
    return "\n".join(rows)


def figures(cases, args):
    out = Path(args.figures)
    out.mkdir(parents=True, exist_ok=True)
    # figure 9a: the error measures, free motion, 1 deg, sigma 0.5 (affine/projective recomputed)
    runs = [run_case("free", 0.5, 1.0, 8, s, metrics=("similarity", "affine", "projective"))
            for s in range(args.seeds)]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    hs = [r[0] for r in runs]
    for key, label in (("rms_px", "2D RMS (px)"), ("err3d_similarity", "3D after similarity"),
                       ("err3d_affine", "3D after affine"), ("err3d_projective", "3D after projective")):
        ax[0].plot(curve(hs, key), label=label)
    ax[0].set(title="(a) error measures: free motion, Δθ=1°, σ=0.5 px", xlabel="iteration",
              ylabel="RMS error (sphere diameter 100)", yscale="log")
    ax[0].legend()
    for sigma in SIGMAS:
        ax[1].plot(curve([r[0] for r in cases[("free", sigma, 1.0, 8)]], "err3d_similarity"),
                   label=f"σ={sigma:g}")
    ax[1].set(title="(b) 3D error after similarity vs noise, Δθ=1°", xlabel="iteration", yscale="log")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(out / "scan_sphere_fig9.png", dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    for col, mode in enumerate(("free", "turntable")):
        for step in STEPS:
            ax[0, col].plot(curve([r[0] for r in cases[(mode, 0.5, step, 8)]], "err3d_similarity"),
                            label=f"Δθ={step:g}°")
        for frames in FRAMES:
            ax[1, col].plot(curve([r[0] for r in cases[(mode, 0.5, 1.0, frames)]], "err3d_similarity"),
                            label=f"N={frames}")
        ax[0, col].set(title=f"(a) {mode} motion, N=8, σ=0.5 px", xlabel="iteration",
                       ylabel="3D RMS after similarity", yscale="log")
        ax[1, col].set(title=f"(b) {mode} motion, Δθ=1°, σ=0.5 px", xlabel="iteration",
                       ylabel="3D RMS after similarity", yscale="log")
        ax[0, col].legend()
        ax[1, col].legend()
    fig.tight_layout()
    fig.savefig(out / "scan_sphere_fig10.png", dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for a, preset, title in ((ax[0], "szeliski93-sphere-general", "(a) rotation and translation"),
                             (ax[1], "szeliski93-sphere-translation", "(b) pure translation")):
        for sigma in (0.0, 0.5, 1.0):
            hs = []
            for s in range(args.seeds):
                sim_runs = run_case("free", sigma, 1.0, 8, s, preset=preset)
                hs.append(sim_runs[0])
            a.plot(curve(hs, "err3d_similarity"), label=f"σ={sigma:g}")
        a.set(title=f"{title}, Δt=(0.41, −0.61, 1.22)", xlabel="iteration",
              ylabel="3D RMS after similarity", yscale="log")
        a.legend()
    fig.tight_layout()
    fig.savefig(out / "scan_sphere_fig11.png", dpi=90)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--figures", default="docs/images")
    ap.add_argument("--table", default=None, help="write the markdown table here")
    ap.add_argument("--json", default=None, help="write the summary numbers here")
    ap.add_argument("--angle-start", choices=("flat", "auto", "pairs"), default="flat",
                    help="the start of the motion (default flat: the paper's; SfmOptions.angle_start)")
    args = ap.parse_args(argv)
    cases = sweep(args)
    text = table(cases)
    print(text)
    if args.table:
        Path(args.table).write_text(text + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps(
            {" ".join(map(str, k)): [r[1]["err3d"]["similarity"] for r in v] for k, v in cases.items()},
            indent=1))
    figures(cases, args)


if __name__ == "__main__":
    main()
