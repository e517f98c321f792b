"""Line segments and projective structure: the paper's figures 12, 13a and 13b, and images to 3D.

    .venv/bin/python bench/lines.py [tracks cube segments projective images upgrade convergence
                                     free-init]

writes docs/images/lines_*.png and prints the numbers (all parts without arguments).

1. cube lines (15 segments, 8 frames, 4 deg), turntable mode, camera known: observed and
   predicted segments after 1 and 5 iterations (figure 12); error vs iteration at sigma 0 and
   0.5 px, 10 % endpoint slide.
2. the paper's 96 sphere points as 48 segments (1 deg): points vs segments vs both, and the
   segments by projective recovery (figure 13a).
3. projective vs Euclidean (free and turntable motion) on the sphere at 1 deg, error after
   projective alignment (figure 13b), over seeds and noise levels; iterations to reach 1.1x the
   final error.
4. rendered cube sequence -> LSD -> matching -> 3D segments, against exact tracks at the same noise.
5. cube lines: the right-angle and the known-calibration upgrades of the projective structure.
6. figure 13b's claim over 8 seeds with one stopping rule, and where free Euclidean LM creeps.
7. cube lines, free motion from the Quan-Kanade start.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from reconstruct.scan.initialise import initial_params  # noqa: E402
from reconstruct.features.segments import detect_sequence, label_with_truth, match_segments  # noqa: E402
from reconstruct.geometry.line_align import align_to_lines, point_to_line_3d  # noqa: E402
from reconstruct.scan.inputs import build_model, segment_problem_inputs, segments_from_point_pairs  # noqa: E402
from reconstruct.scan.lines import LineSfmOptions, LineTruth, reconstruct_segments  # noqa: E402
from reconstruct.scan.projective import (euclidean_from_projective, reconstruct_projective,  # noqa: E402
                                    upgrade_known_calibration, upgrade_right_angles)
from reconstruct.geometry.rig import Camera  # noqa: E402
from reconstruct.features.tracks import Segments, Tracks  # noqa: E402
from turntable_sim.presets import simulate  # noqa: E402

OUT = ROOT / "docs" / "images"


def camera_of(truth):
    K = truth["K"]
    return Camera(K[0][0], (K[0][2], K[1][2]), tuple(truth["q_cam_table"]), tuple(truth["t"]))


def cube(noise, slide, seed=1):
    sim = simulate("lines", "szeliski93-cube-lines", seed=seed, noise=noise, slide=slide, tracks_only=True)
    s = sim.segments
    return Segments(s[:, 0].astype(int), s[:, 1].astype(int), s[:, 2:4], s[:, 4:6]), sim.truth


def sphere(noise, seed=1, step_deg=1.0):
    sim = simulate("object", "szeliski93-sphere", seed=seed, noise=noise, tracks_only=True, step_deg=step_deg)
    t = sim.tracks
    return Tracks(t[:, 0].astype(int), t[:, 1].astype(int), t[:, 2:4]), sim.truth


def sphere_problem(noise, seed):
    """The sphere's tracks as problem inputs (sigma at least 0.1 px), their truth and camera."""
    tracks, truth = sphere(noise, seed)
    return (segment_problem_inputs(None, tracks, sigma_px=max(noise, 0.1)),
            LineTruth(points=np.asarray(truth["points"])), camera_of(truth))


def series(history, key):
    return [h["iteration"] for h in history], [h[key] for h in history]


def fig_cube():
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for noise in (0.0, 0.5):
        segs, truth = cube(noise, 0.1)
        inp = segment_problem_inputs(segs, sigma_px=max(noise, 0.1))
        res = reconstruct_segments(inp, camera_of(truth), LineSfmOptions("turntable"),
                                   truth=LineTruth.from_sim_truth(truth))
        it, e3 = series(res.history, "err3d_lines")
        _, e2 = series(res.history, "perp_px")
        axes[0].semilogy(it, np.maximum(e2, 1e-9), label=f"sigma {noise} px")
        axes[1].semilogy(it, np.maximum(e3, 1e-9), label=f"sigma {noise} px")
        print(f"cube lines sigma {noise}: {res.iterations} it, perp {res.history[-1]['perp_px']:.3f} px, "
              f"3D to true lines {res.history[-1]['err3d_lines']:.3f} (cube side 100), {res.message}")
    axes[0].set(xlabel="iteration", ylabel="RMS perpendicular image error (px)", title="cube lines, 2D")
    axes[1].set(xlabel="iteration", ylabel="RMS endpoint-to-true-line (3D)", title="cube lines, 3D (similarity)")
    for a in axes:
        a.legend()
        a.grid(alpha=0.3)
    fig.suptitle("15 segments, 8 frames, 4 deg, 10 % endpoint slide, turntable, camera known")
    fig.tight_layout()
    fig.savefig(OUT / "lines_cube_convergence.png", dpi=110)


def fig_points_vs_segments(noise=0.5):
    """Figure 13a: the sphere's 96 points, the same as 48 segments, and both; Euclidean
    (turntable, camera known) and projective (segments)."""
    tracks, truth = sphere(noise)
    pts = np.asarray(truth["points"])
    lt = LineTruth(points=pts, segments=pts.reshape(-1, 2, 3))
    segs = segments_from_point_pairs(tracks)
    cam = camera_of(truth)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, inp, key in (("96 points", segment_problem_inputs(None, tracks, sigma_px=noise), "err3d_points"),
                           ("48 segments", segment_problem_inputs(segs, sigma_px=noise), "err3d_lines"),
                           ("both", segment_problem_inputs(segs, tracks, sigma_px=noise), "err3d_points")):
        res = reconstruct_segments(inp, cam, LineSfmOptions("turntable"), truth=lt)
        it, e = series(res.history, key)
        axes[1].semilogy(it, e, label=name)
        perp = "perp_px" if key == "err3d_lines" else "point_px"
        axes[0].semilogy(*series(res.history, perp), label=f"{name} ({perp})")
        print(f"fig 13a sphere 1 deg sigma {noise}: {name}: {res.iterations} it, final {key} {e[-1]:.3f}, "
              f"{perp} {res.history[-1][perp]:.3f}")
    inp = segment_problem_inputs(segs, sigma_px=noise)
    pr = reconstruct_projective(inp, cam, 60, truth=lt)
    it, e = series(pr.history, "err3d_lines")
    axes[1].semilogy(it, e, "--", label="48 segments, projective (PSR)")
    axes[0].semilogy(*series(pr.history, "perp_px"), "--", label="48 segments, PSR (perp_px)")
    print(f"fig 13a sphere 1 deg sigma {noise}: 48 segments projective: {pr.iterations} it, "
          f"final err3d_lines (projective alignment) {e[-1]:.3f}")
    axes[0].set(xlabel="iteration", ylabel="RMS image error (px)", title="2D")
    axes[1].set(xlabel="iteration", ylabel="RMS 3D error (similarity; PSR projective)", title="3D")
    for a in axes:
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.suptitle(f"figure 13a: sphere, 8 frames, 1 deg, sigma {noise} px")
    fig.tight_layout()
    fig.savefig(OUT / "lines_points_vs_segments.png", dpi=110)


def iterations_to(errors, factor=1.1):
    final = errors[-1]
    return next(i for i, e in enumerate(errors) if e <= factor * final + 1e-9)


def fig_tracks(noise=0.5):
    """Figure 12: observed segments and the predicted ones after 1 and 5 iterations (LM is
    deterministic, so a solve stopped at k iterations is iterate k of the full solve)."""
    segs, truth = cube(noise, 0.1)
    inp = segment_problem_inputs(segs, sigma_px=noise)
    cam = camera_of(truth)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4), sharex=True, sharey=True)
    ends = inp.endpoint_index()
    for ax, k in zip(axes, (0, 1, 5)):
        if k == 0:
            u1, u2 = segs.uv1, segs.uv2
            title = "observed segments, 8 frames"
        else:
            r = reconstruct_segments(inp, cam, LineSfmOptions("turntable", max_iterations=k, depth_check=False))
            uv = r.model.project(r.params)
            first = {(int(i), int(j)): q for q, (i, j) in enumerate(zip(inp.ipoint, inp.iframe))}
            pairs = [(first[(int(a), j)], first[(int(b), j)]) for a, b in ends for j in range(inp.n_frames)
                     if (int(a), j) in first]
            u1 = uv[[p[0] for p in pairs]]
            u2 = uv[[p[1] for p in pairs]]
            title = f"predicted after {k} iteration{'s' if k > 1 else ''} (perp {r.perpendicular_rms_px():.2f} px)"
        for a, b in zip(u1, u2):
            ax.plot([a[0], b[0]], [a[1], b[1]], "-", lw=0.7, color="tab:blue")
        ax.set(title=title, aspect="equal")
    axes[0].invert_yaxis()
    fig.suptitle(f"figure 12: 15 segments, 8 frames, 4 deg, sigma {noise} px, 10 % slide (turntable, camera known)")
    fig.tight_layout()
    fig.savefig(OUT / "lines_tracks.png", dpi=110)


def fig_projective(noises=(0.0, 0.1, 0.5), seeds=(1, 2, 3, 4)):
    """Figure 13b: from the same flat start, error after projective alignment per iteration;
    projective and free-motion Euclidean each plain and with the depth check (an 8-iteration probe,
    then both it and its depth reflection continued; the better kept)."""
    fig, axes = plt.subplots(1, len(noises), figsize=(4.2 * len(noises), 3.8))
    for ax, noise in zip(axes, noises):
        counts = {}
        for seed in seeds:
            inp, lt, cam = sphere_problem(noise, seed)
            runs = {}
            for check in (False, True):
                tag = " + depth check" if check else ""
                runs["projective" + tag] = reconstruct_projective(inp, cam, 60, truth=lt, depth_check=check)
                runs["free" + tag] = reconstruct_segments(inp, cam, LineSfmOptions(
                    "free", max_iterations=60, depth_check=check, truth_kind="projective"), truth=lt)
            runs["turntable"] = reconstruct_segments(inp, cam, LineSfmOptions(
                "turntable", max_iterations=60, depth_check=False, truth_kind="projective"), truth=lt)
            for name, r in runs.items():
                e = [h["err3d_points"] for h in r.history]
                counts.setdefault(name, []).append((iterations_to(e), r.iterations, e[-1]))
                if seed == seeds[0]:
                    ax.semilogy(range(len(e)), np.maximum(e, 1e-6), "--" if "depth" in name else "-", label=name)
        for name, c in counts.items():
            c = np.array(c)
            print(f"fig 13b sphere 1 deg sigma {noise}: {name}: iterations to 1.1x final "
                  f"{c[:, 0].astype(int).tolist()}, solver iterations {c[:, 1].astype(int).tolist()}, "
                  f"final error {np.round(c[:, 2], 3).tolist()}", flush=True)
        ax.set(xlabel="iteration", ylabel="RMS 3D error after projective alignment", title=f"sigma {noise} px, seed {seeds[0]}")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle("figure 13b: sphere, 96 points, 8 frames, 1 deg; projective vs Euclidean from one flat start")
    fig.tight_layout()
    fig.savefig(OUT / "lines_projective_vs_euclidean.png", dpi=110)


def endpoint_line_errors(res, truth_ends, labels):
    """3D distances ``(2k,)`` of the recovered endpoints of the labelled tracks to their true lines
    after the best similarity (:func:`align_to_lines`), and the alignment."""
    inp = res.inputs
    known = np.array([int(s) in labels for s in inp.segment_ids])
    tl = truth_ends[[labels[int(s)] for s in inp.segment_ids[known]]]
    al = align_to_lines(res.segments_xyz()[known], tl)
    off = np.linalg.norm(point_to_line_3d(al.aligned_ends.reshape(-1, 3), np.repeat(tl, 2, axis=0)), axis=1)
    return off, al


def images_to_segments(noise_seeds=range(1, 6)):
    """Rendered cube -> LSD + ridge refit -> matching -> 3D; then the same (frame, edge)
    observations made from the exact projected edges with Gaussian noise of the detections' RMS
    offset from the true lines, for comparison."""
    sim = simulate("lines", "szeliski93-cube-lines", seed=1)
    truth = sim.truth
    per = detect_sequence(sim.images, ridge=True)
    segs = match_segments(per)
    c = np.array(truth["centres_px"], float)
    true_px = c.reshape(len(c), -1, 2, 2)
    labels = label_with_truth(segs, true_px)
    inp = segment_problem_inputs(segs, sigma_px=0.5)
    cam = camera_of(truth)
    res = reconstruct_segments(inp, cam, LineSfmOptions("turntable", reject_sigma=3.0))
    ends = np.asarray(truth["points"])[np.asarray(truth["segments"])]
    off, err = endpoint_line_errors(res, ends, labels)
    # image accuracy of the detections against the true projected lines
    perp = []
    for k in range(len(segs)):
        sid = int(segs.segment[k])
        if sid in labels:
            t = true_px[segs.frame[k], labels[sid]]
            d = (t[1] - t[0]) / np.linalg.norm(t[1] - t[0])
            n = np.array([-d[1], d[0]])
            perp += [n @ (segs.uv1[k] - t[0]), n @ (segs.uv2[k] - t[0])]
    sigma = float(np.sqrt(np.mean(np.square(perp))))
    print(f"images: {[len(p) for p in per]} merged segments per frame, {np.unique(segs.segment).size} tracks "
          f"kept, {len(labels)} follow a true segment ({len(set(labels.values()))} of 15 covered); "
          f"detected endpoints off the true lines: RMS {sigma:.3f} px, max {np.max(np.abs(perp)):.3f} px; "
          f"reconstruction {res.status}, {res.iterations} it, {int(res.rejected.sum())} rejected, "
          f"perp {res.perpendicular_rms_px():.3f} px, 3D to true lines RMS {err.rms_lines:.3f}, median "
          f"{np.median(off):.3f}, max {off.max():.3f} (cube side 100)", flush=True)
    # the same observations from the exact projected edges, Gaussian noise of the detections' RMS
    keep = np.array([int(s) in labels for s in segs.segment])
    f, sid = segs.frame[keep], segs.segment[keep]
    exact = true_px[f, [labels[int(s)] for s in sid]]
    lab = {int(s): labels[int(s)] for s in sid}
    stats = []
    for seed in noise_seeds:
        noisy = exact + np.random.default_rng(seed).normal(0, sigma, exact.shape)
        r = reconstruct_segments(segment_problem_inputs(Segments(f, sid, noisy[:, 0], noisy[:, 1]), sigma_px=0.5),
                                 cam, LineSfmOptions("turntable", reject_sigma=3.0))
        o, a = endpoint_line_errors(r, ends, lab)
        stats.append((np.median(o), a.rms_lines))
    stats = np.array(stats)
    print(f"exact segment tracks, same observations, sigma {sigma:.3f} px, noise seeds "
          f"{list(noise_seeds)}: median {np.round(stats[:, 0], 3).tolist()}, RMS "
          f"{np.round(stats[:, 1], 3).tolist()}", flush=True)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    axes[0].imshow(sim.images[0], cmap="gray")
    for s in per[0]:
        axes[0].plot(s[[0, 2]], s[[1, 3]], "r-", lw=1)
    axes[0].set(title="frame 0: refined segments (ambiguous ones dropped)", xlim=(180, 460), ylim=(380, 150))
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    axes[1].remove()
    for a, b in err.aligned_ends:
        ax3.plot(*np.c_[a, b], "b-")
    for a, b in ends:
        ax3.plot(*np.c_[a, b], "k:", lw=0.8)
    ax3.set(title="recovered (blue, aligned) vs true (dotted)")
    fig.tight_layout()
    fig.savefig(OUT / "lines_images_to_3d.png", dpi=110)


def convergence_counts(result) -> tuple:
    """(solver iterations, accepted steps, iterations until the cost is within 1e-3 of its final
    value, iterations until the 3D error is within 1.1x its final value, final 3D error) of one
    solve whose history carries ``err3d_points``."""
    h = result.history
    cost = np.array([x["cost"] for x in h])
    accepted = int(sum(bool(x.get("accepted", True)) for x in h[1:]))
    to_cost = next(i for i, c in enumerate(cost) if c <= cost[-1] * (1 + 1e-3) + 1e-12)
    e = [x["err3d_points"] for x in h]
    return result.iterations, accepted, to_cost, iterations_to(e), e[-1]


def convergence(noises=(0.0, 0.1, 0.5), seeds=range(1, 9), max_iterations=100):
    """Figure 13b's claim over 8 seeds: projective (eq. 7), free-motion Euclidean and turntable
    Euclidean on the sphere (96 points, 8 frames, 1 deg), each with the depth check (the turntable
    without), the engine's one stopping rule for all (SolveOptions defaults: relative cost change
    1e-6). Counted: solver iterations (rejected steps included), accepted steps, iterations to a
    cost within 1e-3 of the final, iterations to 1.1x the final 3D error after projective
    alignment. Then, for the longest free solve (sigma 0.5, seed 2), its 3D error after a similarity
    and after a projective alignment along the iterations: where the cost creeps on."""
    for noise in noises:
        counts = {}
        for seed in seeds:
            inp, lt, cam = sphere_problem(noise, seed)
            runs = {"projective": reconstruct_projective(inp, cam, max_iterations, truth=lt),
                    "free": reconstruct_segments(inp, cam, LineSfmOptions(
                        "free", max_iterations=max_iterations, truth_kind="projective"), truth=lt),
                    "turntable": reconstruct_segments(inp, cam, LineSfmOptions(
                        "turntable", max_iterations=max_iterations, depth_check=False,
                        truth_kind="projective"), truth=lt)}
            for name, r in runs.items():
                counts.setdefault(name, []).append(convergence_counts(r))
        for name, c in counts.items():
            c = np.array(c)
            print(f"convergence sphere 1 deg sigma {noise}: {name}: solver iterations "
                  f"{c[:, 0].astype(int).tolist()}, accepted {c[:, 1].astype(int).tolist()}, to cost "
                  f"1e-3 {c[:, 2].astype(int).tolist()}, to 1.1x 3D error {c[:, 3].astype(int).tolist()}, "
                  f"final 3D error {np.round(c[:, 4], 2).tolist()}", flush=True)
    tracks, truth = sphere(0.5, 2)
    inp = segment_problem_inputs(None, tracks, sigma_px=0.5)
    lt = LineTruth(points=np.asarray(truth["points"]))
    for kind in ("similarity", "projective"):
        r = reconstruct_segments(inp, camera_of(truth), LineSfmOptions(
            "free", max_iterations=max_iterations, truth_kind=kind), truth=lt)
        marks = [i for i in (5, 10, 20, 40, 60, 80) if i < len(r.history)] + [len(r.history) - 1]
        print(f"convergence free sigma 0.5 seed 2: 3D error after {kind} alignment at iterations "
              f"{marks}: {[round(r.history[i]['err3d_points'], 2) for i in marks]}; cost "
              f"{[round(r.history[i]['cost'], 1) for i in marks]}", flush=True)


#: the cube preset's edges by direction and the perpendicular pairs of directions (right angles)
CUBE_GROUPS = [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10, 11]]
CUBE_RIGHT_ANGLES = [(0, 1), (1, 2), (0, 2)]


def upgrades(noises=(0.0, 0.1, 0.5), seeds=(1, 2, 3, 4), refine_iterations=200):
    """Cube lines (8 frames, 4 deg, 10 % slide): projective recovery, then the right-angle upgrade
    (with square pixels; the normalising camera 30 % off in f, 25 px off in pp), refined by
    free-motion Euclidean bundle adjustment with the intrinsics it recovered, and the
    known-calibration upgrade (true camera) refined with the true camera; against the direct
    free-motion and turntable solves (true camera).
    3D error: RMS endpoint-to-true-line distance after the best similarity (cube side 100)."""
    for noise in noises:
        rows = {}
        for seed in seeds:
            segs, truth = cube(noise, 0.1, seed)
            cam = camera_of(truth)
            guess = Camera(1.3 * cam.f_px, (cam.pp[0] + 20, cam.pp[1] - 15), cam.q_cam_table, cam.t_cam_table)
            inp = segment_problem_inputs(segs, sigma_px=max(noise, 0.1))
            lt = LineTruth.from_sim_truth(truth)
            ends = lt.segments[inp.segment_ids]

            def err(points):
                return align_to_lines(points[inp.endpoint_index()], ends).rms_lines

            for name, c, up in (("right angles", guess, upgrade_right_angles),
                                ("calibration", cam, lambda pr, *_: upgrade_known_calibration(pr))):
                pr = reconstruct_projective(inp, c, 100)
                u = up(pr, CUBE_GROUPS, CUBE_RIGHT_ANGLES)
                if u.status != "ok":
                    print(f"upgrade cube sigma {noise} seed {seed}: {name}: {u.status}: {u.message}")
                    rows.setdefault(name, []).append((np.nan, np.nan, -1, np.nan))
                    continue
                # the right-angle path refines with the intrinsics it recovered, not the true ones
                c_ref = cam if u.K is None else Camera(
                    c.f_px * float(np.median(u.K[:, 0, 0])),
                    tuple(np.median(u.K[:, :2, 2], axis=0) * c.f_px + np.asarray(c.pp)),
                    cam.q_cam_table, cam.t_cam_table)
                ref = euclidean_from_projective(u, inp, c_ref, refine_iterations, truth=lt)
                rows.setdefault(name, []).append((err(u.points), ref.history[-1]["err3d_lines"],
                                                  ref.iterations, 100 * (c_ref.f_px / cam.f_px - 1)))
            for name, mode in (("free (flat start)", "free"), ("turntable", "turntable")):
                r = reconstruct_segments(inp, cam, LineSfmOptions(mode, max_iterations=refine_iterations), truth=lt)
                rows.setdefault(name, []).append((np.nan, r.history[-1]["err3d_lines"], r.iterations, np.nan))
        for name, r in rows.items():
            r = np.array(r)
            print(f"upgrade cube sigma {noise}: {name}: linear {np.round(r[:, 0], 3).tolist()}, refined "
                  f"{np.round(r[:, 1], 3).tolist()} in {r[:, 2].astype(int).tolist()} it, f error % "
                  f"{np.round(r[:, 3], 2).tolist()}", flush=True)


def free_from_quan_kanade(noises=(0.0, 0.1, 0.5), seeds=(1, 2, 3, 4)):
    """Cube lines (8 frames, 4 deg, 10 % slide), free motion with the camera known, started from
    the Quan-Kanade affine line factorisation (reconstruct.scan.initialise) instead of the flat start;
    3D error before and after the solve (endpoint-to-true-line RMS after the best similarity)."""
    for noise in noises:
        out = []
        for seed in seeds:
            segs, truth = cube(noise, 0.1, seed)
            cam = camera_of(truth)
            inp = segment_problem_inputs(segs, sigma_px=max(noise, 0.1))
            init = initial_params("quan-kanade", segs, cam, build_model(inp, "rigid", "p2"))
            if not init.usable:
                out.append(init.status)
                continue
            r = reconstruct_segments(inp, cam, LineSfmOptions("free", max_iterations=200, depth_check=False),
                                     truth=LineTruth.from_sim_truth(truth), start=init.params)
            out.append(f"{r.history[0]['err3d_lines']:.2f}->{r.history[-1]['err3d_lines']:.2f} ({r.iterations} it)")
        print(f"quan-kanade start, free, cube sigma {noise}: {out}", flush=True)


PARTS = {"tracks": fig_tracks, "cube": fig_cube, "segments": fig_points_vs_segments,
         "projective": fig_projective, "images": images_to_segments, "upgrade": upgrades,
         "convergence": convergence, "free-init": free_from_quan_kanade}

if __name__ == "__main__":
    OUT.mkdir(parents=True, exist_ok=True)
    for part in sys.argv[1:] or PARTS:    # e.g. `bench/lines.py projective images`
        PARTS[part]()
