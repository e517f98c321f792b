"""Simulated experiments of the factorisation methods: Quan & Kanade (1997) tables I-III, and
Oliensis & Werman (2000) section 5 style measures on synthetic perspective sequences.

Quan--Kanade, section XII-A:

Setup as in the paper: 21 line segments inside a 300 mm cube, three affine views covering about
45 degrees, 512 x 512 images. Each image segment is resampled into evenly spaced points (as many as
its length in pixels for table I, a quarter of that for table II), each point is perturbed by
uniform noise of +-a pixels in both coordinates, and the perturbed segment is the least-squares line
through them. The three-view linear algorithm then reconstructs the lines; the "average residual
error" is the mean distance of the measured segment midpoints to the reprojected 3D lines.

We also report the distance of the *noise-free* midpoints to the reprojected lines (accuracy), and
the line factorisation over more views (beyond the paper's tables).

Oliensis--Werman: 11 images (as the Castle sequence), camera centres within +-1.2 of the
reference at depths 8..12 (|T|/Z_min <= 0.26), rotations ~5 degrees, a 0.6 rad field of view,
Gaussian image noise of 0.5 to 2 px at f = 1000 px. Reported: mean fractional errors of B, of the
translations and of Z, and the mean rotation error in degrees (global scale fixed on the
translations), for points only, points + lines and lines only; the same with the bas-relief
recomputation; the uncalibrated variant (section 4) on the same kind of sequences seen by
cameras whose focal length changes per image; and the intensity variant (section 3.4) on
ray-traced image sequences of a textured sphere against motion size and noise.

Missing data (``--part missing``): Tomasi--Kanade on orthographic scenes with random dropouts and
turntable-like bands of visibility; the line factorisation on the tables' scenes over 8 views with
lines dropped at random.

Usage: ``python bench/factorization.py [--part qk|missing|ow|ow-bas-relief|ow-direct|ow-projective|all]
[--trials N] [--seed S]``; prints markdown tables.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import reconstruct.scan.factorization.oliensis_werman as ow  # noqa: E402
import reconstruct.scan.factorization.oliensis_werman_direct as owd  # noqa: E402
import reconstruct.scan.factorization.oliensis_werman_projective as owp  # noqa: E402
import reconstruct.scan.factorization.quan_kanade as qk  # noqa: E402

PAPER_TABLE_I = {0.5: 0.045, 1.5: 0.061, 2.5: 0.10, 3.5: 0.15, 4.5: 0.20, 5.5: 0.25}
PAPER_TABLE_II = {0.5: 0.077, 1.5: 0.26, 2.5: 0.31, 3.5: 0.44, 4.5: 0.65, 5.5: 1.1}
PAPER_TABLE_III = {8: 1.9, 13: 1.6, 17: 0.59, 21: 0.26}


def affine_cameras(rng, n_views, span_deg=45.0):
    """Affine cameras (n_views, 2, 4), pixels per mm ~1.2, looking 25 degrees down at the cube."""
    cams = []
    for a in np.linspace(0, span_deg, n_views):
        R = Rotation.from_euler("zx", [a, 115], degrees=True).as_matrix()
        K = 1.2 * np.array([[1.0, 0.0], [0.0, 1.0]]) * rng.uniform(0.97, 1.03)
        cams.append(np.hstack([K @ R[:2], (255.5 + rng.uniform(-10, 10, 2))[:, None]]))
    return np.array(cams)


def segments_in_cube(rng, cams, n_lines, min_px=30.0):
    """Noise-free image segments (n_views, n_lines, 2, 2) of 3D segments with both endpoints
    uniform in the 300 mm cube, redrawn while shorter than ``min_px`` in some view."""
    def project(X):
        return np.einsum("fij,pj->fpi", cams[:, :, :3], X) + cams[:, None, :, 3]
    out = []
    while len(out) < n_lines:
        P = rng.uniform(-150, 150, (2, 3))
        seg = np.stack([project(P[:1])[:, 0], project(P[1:])[:, 0]], axis=1)
        if np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1).min() > min_px:
            out.append(seg)
    return np.stack(out, axis=1)


def perturb(rng, segments, half_width_px, points_per_px):
    """Resample each segment, add uniform noise to every point, refit a line (section XII-A)."""
    out = np.empty_like(segments)
    for f, l in np.ndindex(segments.shape[:2]):
        a, b = segments[f, l]
        k = max(2, int(round(points_per_px * np.linalg.norm(b - a))))
        t = np.linspace(0, 1, k)[:, None]
        pts = a + t * (b - a) + rng.uniform(-half_width_px, half_width_px, (k, 2))
        out[f, l] = qk.fit_line(pts)
    return out


def errors(rec, measured, truth):
    """(paper's average residual error, distance of noise-free midpoints), pixels."""
    proj = qk.project_lines(rec.cameras, rec.line_points, rec.line_directions)
    mid = truth.mean(axis=2)
    acc = float(np.mean(np.abs(np.sum(proj[..., :2] * mid, -1) + proj[..., 2])))
    return qk.average_residual_px(rec.cameras, rec.line_points, rec.line_directions,
                                  measured), acc


def reconstruct(measured, refine=20, shape="pencil"):
    """The three-view algorithm's better solution, or the n-view factorisation."""
    if len(measured) == 3:
        return qk.quan_kanade_three_views(measured, shape=shape)[0]
    return qk.quan_kanade(measured, refine_iterations=refine, shape=shape)


def run_cell(seed, trials, n_views, n_lines, half_width_px, points_per_px, refine=20,
             shape="pencil"):
    rng = np.random.default_rng(seed)
    res, acc = [], []
    for _ in range(trials):
        cams = affine_cameras(rng, n_views)
        truth = segments_in_cube(rng, cams, n_lines)
        measured = perturb(rng, truth, half_width_px, points_per_px)
        rec = reconstruct(measured, refine, shape)
        r, a = errors(rec, measured, truth)
        res.append(r)
        acc.append(a)
    return np.mean(res), np.median(res), np.mean(acc)


def perspective_sequence(rng, n_images, n_points, n_lines, sigma):
    """Calibrated images of points and segments (see the module docstring) and the truth."""
    def sample(k):
        z = rng.uniform(8, 12, k)
        return np.stack([rng.uniform(-0.3, 0.3, k) * z, rng.uniform(-0.3, 0.3, k) * z, z], -1)
    Q = sample(n_points)
    L1, L2 = np.zeros((0, 3)), np.zeros((0, 3))
    while len(L1) < n_lines:  # lines passing within 5 of the reference centre point at it
        a, b = sample(1), sample(1)
        d = (b - a) / np.linalg.norm(b - a)
        if np.linalg.norm(a - (a @ d.T) * d) > 5:
            L1, L2 = np.vstack([L1, a]), np.vstack([L2, b])
    T = np.vstack([np.zeros(3), rng.uniform(-1.2, 1.2, (n_images - 1, 3))])
    w = np.radians(5.0) * rng.normal(size=(n_images - 1, 3)) / np.sqrt(3)
    R = np.vstack([np.eye(3)[None], Rotation.from_rotvec(w).as_matrix()])

    def project(X):
        p = np.einsum("fij,fpj->fpi", R, X[None] - T[:, None])
        return p[..., :2] / p[..., 2:]
    q = project(Q) + rng.normal(0, sigma, (n_images, n_points, 2))
    seg = np.stack([project(L1), project(L2)], axis=2) + rng.normal(0, sigma,
                                                                     (n_images, n_lines, 2, 2))
    A = np.cross(L1, L2)
    n = np.cross(L2 - L1, A)
    return q, seg, dict(Q=Q, T=T, R=R, B=-n / np.sum(n * L1, axis=1, keepdims=True))


def ow_errors(res, truth):
    """Mean fractional errors of B, T, Z and mean rotation error (degrees)."""
    T, Th = truth["T"][1:], res.c_cam_in_ref[1:]
    s = np.sum(Th * T) / np.sum(Th * Th)
    dR = np.einsum("fji,fjk->fik", res.R_cam_ref[1:], truth["R"][1:])
    out = {"B": np.nan, "Z": np.nan,
           "T": np.mean(np.linalg.norm(s * Th - T, axis=1) / np.linalg.norm(T, axis=1)),
           "R_deg": np.degrees(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec(), axis=1)).mean()}
    if len(res.points):
        out["Z"] = np.mean(np.abs(s * res.points[:, 2] - truth["Q"][:, 2]) / truth["Q"][:, 2])
    if len(res.line_B):
        out["B"] = np.mean(np.linalg.norm(res.line_B / s - truth["B"], axis=1)
                           / np.linalg.norm(truth["B"], axis=1))
    return out


def run_ow(seed, trials, bas_relief=False):
    print(f"\nOliensis-Werman{' with the bas-relief recomputation' if bas_relief else ''}, 11 "
          f"images, {trials} sequences per noise level, every feature set taken from the same "
          "sequences (median over sequences; fractional errors except rotation)\n")
    print("| noise (px at f=1000) | features | B | T | rotation (deg) | Z | usable |\n"
          "| --- | --- | --- | --- | --- | --- | --- |")
    subsets = (("28 points", 28, 0), ("14 points + 14 lines", 14, 14),
               ("28 points + 28 lines", 28, 28), ("28 lines", 0, 28))
    for sigma_px in (0.5, 1.0, 2.0):
        rng = np.random.default_rng(seed)
        errs = {label: [] for label, _, _ in subsets}
        usable = dict.fromkeys(errs, 0)
        for _ in range(trials):
            q, seg, truth = perspective_sequence(rng, 11, 28, 28, sigma_px / 1000)
            for label, n_p, n_l in subsets:
                sub = dict(truth, Q=truth["Q"][:n_p], B=truth["B"][:n_l])
                res = ow.oliensis_werman(q[:, :n_p] if n_p else None,
                                         seg[:, :n_l] if n_l else None, bas_relief=bas_relief)
                usable[label] += res.usable
                errs[label].append(ow_errors(res, sub))
        for label, _, _ in subsets:
            med = {k: np.median([e[k] for e in errs[label]]) for k in ("B", "T", "R_deg", "Z")}
            fmt = {k: "-" if np.isnan(v) else f"{v:.3g}" for k, v in med.items()}
            print(f"| {sigma_px} | {label} | {fmt['B']} | {fmt['T']} | {fmt['R_deg']} | "
                  f"{fmt['Z']} | {usable[label]}/{trials} |")


def camera_matrices_varying(rng, n_images):
    """Pixel cameras of focal length 900..1100 px (aspect 1.02, principal point (320, 240)),
    one per image: the uncalibrated case of section 4."""
    f = rng.uniform(900, 1100, n_images)
    return np.array([[[fi, 0, 320.0], [0, 1.02 * fi, 240.0], [0, 0, 1]] for fi in f])


def run_ow_projective(seed, trials):
    print(f"\nOliensis-Werman, uncalibrated (section 4), 11 images, focal lengths 900-1100 px "
          f"changing per image, {trials} sequences per noise level (medians over all, refused "
          "ones included). Z: fractional error after fitting the ambiguity 1/Z -> d/Z + a u + "
          "b v + c (lines: their inverse depth at the reference endpoints, same fit); epipole: "
          "angle between t_i and K_0 T_i; beside it the calibrated algorithm on the same "
          "sequences (given the true K), measured the same way\n")
    print("| noise (px) | features | projective: Z | Z lines | epipole (deg) | reprojection / "
          "noise | usable | calibrated: Z | Z lines | epipole (deg) | usable |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    subsets = (("28 points", 28, 0), ("14 points + 14 lines", 14, 14))
    for sigma_px in (0.5, 1.0, 2.0):
        rng = np.random.default_rng(seed)
        rows = {(label, m): [] for label, _, _ in subsets for m in "pc"}
        usable = dict.fromkeys(rows, 0)
        for _ in range(trials):
            q, seg, truth = perspective_sequence(rng, 11, 28, 14, 0.0)
            Ks = camera_matrices_varying(rng, 11)
            uv = np.einsum("fij,fmj->fmi", Ks, ow.homogeneous(q))[..., :2]
            uv = uv + rng.normal(0, sigma_px, uv.shape)
            seg_uv = np.einsum("fij,flej->flei", Ks, ow.homogeneous(seg))[..., :2]
            seg_uv = seg_uv + rng.normal(0, sigma_px, seg_uv.shape)
            K_inv = np.linalg.inv(Ks)
            xy = np.einsum("fij,fmj->fmi", K_inv, ow.homogeneous(uv))[..., :2]
            seg_xy = np.einsum("fij,flej->flei", K_inv, ow.homogeneous(seg_uv))[..., :2]
            for label, n_p, n_l in subsets:
                sub = dict(truth, Q=truth["Q"][:n_p], B=truth["B"][:n_l])
                lines_uv, lines_xy = (seg_uv[:, :n_l], seg_xy[:, :n_l]) if n_l else (None, None)
                res = owp.oliensis_werman_projective(uv[:, :n_p], lines_uv)
                usable[(label, "p")] += res.usable
                rows[(label, "p")].append(projective_errors(
                    res.inverse_depth, res.line_B_uv, res.t_uv, sub, Ks[0], uv[0, :n_p],
                    seg_uv[0, :n_l], K_inv[0]) + [res.reprojection_rms_px / sigma_px])
                cal = ow.oliensis_werman(xy[:, :n_p], lines_xy)
                usable[(label, "c")] += cal.usable
                rows[(label, "c")].append(projective_errors(
                    1 / cal.points[:, 2], cal.line_B, cal.c_cam_in_ref, sub, np.eye(3),
                    xy[0, :n_p], seg_xy[0, :n_l], np.eye(3)))
        for label, _, n_l in subsets:
            p, c = (np.median(rows[(label, m)], axis=0) for m in "pc")
            zl = (f"{p[1]:.3g}", f"{c[1]:.3g}") if n_l else ("-", "-")
            print(f"| {sigma_px} | {label} | {p[0]:.3g} | {zl[0]} | {p[2]:.3g} | {p[3]:.3g} | "
                  f"{usable[(label, 'p')]}/{trials} | {c[0]:.3g} | {zl[1]} | {c[2]:.3g} | "
                  f"{usable[(label, 'c')]}/{trials} |")


def projective_errors(inverse_depth, B, t, truth, K0, uv0, seg_uv0, K0_inv):
    """[fractional error of Z after the 4-parameter ambiguity (median over points), the same for
    the lines' inverse depths -B.(u, v, 1) at the reference endpoints (NaN without lines), mean
    angle in degrees between t_i and K_0 T_i]. ``truth["B"]`` is in calibrated coordinates:
    ``K0_inv`` maps the endpoints there."""
    zt = 1 / truth["Q"][:, 2]
    A = np.column_stack([zt, ow.homogeneous(uv0)])
    coef = np.linalg.lstsq(A, inverse_depth, rcond=None)[0]
    Z = np.median(np.abs(inverse_depth - A @ coef) / np.abs(coef[0] * zt))
    Z_lines = np.nan
    if len(B):
        ends = ow.homogeneous(seg_uv0)  # (l, 2, 3)
        z_line = -np.einsum("li,lei->le", truth["B"], ends @ K0_inv.T)
        z_est = -np.einsum("li,lei->le", B, ends)
        Z_lines = np.median(np.abs(z_est - coef[0] * z_line - ends @ coef[1:])
                            / np.abs(coef[0] * z_line))
    t_true = truth["T"][1:] @ K0.T
    t = t[1:] * np.sign(np.sum(t[1:] * t_true, 1))[:, None]
    ang = np.arctan2(np.linalg.norm(np.cross(t, t_true), axis=1), np.sum(t * t_true, 1))
    return [Z, Z_lines, float(np.degrees(ang).mean())]


def max_shift_px(truth, K):
    """Largest image shift of a reference pixel's 3D point over the sequence, pixels."""
    h, w = truth["zeta"].shape
    v, u = np.mgrid[:h, :w]
    p = np.linalg.solve(K, ow.homogeneous(np.stack([u.ravel(), v.ravel()], -1).astype(float)).T)
    xy = owd.exact_positions(p.T[:, :2], truth["zeta"].ravel(), truth["T"], truth["R"])
    return float(np.max(np.linalg.norm((xy - p.T[None, :, :2]) * K[0, 0], axis=-1)))


def run_ow_direct(seed, trials):
    from turntable_sim.small_motion import K_SPHERE, textured_sphere_sequence

    print(f"\nOliensis-Werman from intensities (section 3.4): 8 ray-traced 160 x 120 images of a "
          f"textured sphere (depths 5-8, 0.8 x 0.6 rad field of view), {trials} sequences per "
          "row (medians over the usable ones). Fractional errors of T and Z (median over "
          "pixels), rotation error in degrees\n")
    print("| camera centres within | rotations (deg) | largest shift (px) | noise | smoothing (px) "
          "| T | rotation (deg) | Z | usable |\n| --- | --- | --- | --- | --- | --- | --- | --- "
          "| --- |")
    cells = [(t, 10 * t, 0.0, 1.0) for t in (0.02, 0.05, 0.1, 0.2, 0.3, 0.4)]
    cells += [(0.2, 2.0, noise, sm) for sm in (1.0, 2.0) for noise in (0.0025, 0.005, 0.01,
                                                                        0.02)]
    for t_max, rot_deg, noise, sm in cells:
        errs, shift, usable = [], [], 0
        for k in range(trials):
            images, truth = textured_sphere_sequence(seed + k, t_max=t_max, rot_deg=rot_deg, noise=noise)
            shift.append(max_shift_px(truth, K_SPHERE))
            res = owd.oliensis_werman_direct(images, K_SPHERE, smoothing_px=sm)
            usable += res.usable
            if res.usable:
                errs.append(list(owd.errors_against_truth(res, truth["T"], truth["R"],
                                                          truth["zeta"]).values()))
        med = np.median(errs, axis=0) if errs else [np.nan] * 3
        print(f"| +-{t_max} | ~{rot_deg} | {np.median(shift):.1f} | {noise} | {sm} | "
              f"{med[0]:.3g} | {med[1]:.3g} | {med[2]:.3g} | {usable}/{trials} |")


def table_iii_cell(seed, trials, n_lines, points_per_px):
    """Table III's setting, the first ``n_lines`` of 21 segments per scene: mean and median of the
    paper's residual on those lines, and of the residual over all 21 measured midpoints with the
    cameras from the first ``n_lines`` (the 21 lines then found from the pencils, eq. 21)."""
    rng = np.random.default_rng(seed)
    used, held = [], []
    for _ in range(trials):
        cams = affine_cameras(rng, 3)
        measured = perturb(rng, segments_in_cube(rng, cams, 21), 1.5, points_per_px)
        rec = reconstruct(measured[:, :n_lines])
        used.append(rec.residual_px)
        X, d = qk.lines_from_planes(rec.cameras, qk.image_lines(measured))
        held.append(qk.average_residual_px(rec.cameras, X, d, measured))
    return [f(v) for v in (used, held) for f in (np.mean, np.median)]


def run_table_iii(seed, trials):
    print(f"\nTable III (noise +-1.5 px), 3 views, {trials} scenes of 21 segments per row, the "
          "first n used; residual on the n lines (the paper's measure) and on all 21 lines with "
          "the cameras of the n\n")
    print("| lines | paper | points = length: n lines, mean | median | points = length / 4: n "
          "lines, mean | median | all 21 lines, mean | median |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- |")
    for n, paper in PAPER_TABLE_III.items():
        full = table_iii_cell(seed, trials, n, 1.0)[:2]
        quarter = table_iii_cell(seed, trials, n, 0.25)
        print(f"| {n} | {paper} | " + " | ".join(f"{v:.3f}" for v in full + quarter) + " |")


def run_shapes(seed, trials):
    print(f"\nThe 3D lines by eq. (21) (pencil) and eq. (22) (minimal), 21 lines, {trials} scenes "
          "per row, the same scenes for both: mean residual / mean noise-free-midpoint distance\n")
    print("| views | points per px | noise | eq. (21) residual | eq. (22) residual | eq. (21) "
          "noise-free | eq. (22) noise-free |\n| --- | --- | --- | --- | --- | --- | --- |")
    for n_views in (3, 8):
        for rate in (1.0, 0.25):
            for a in (0.5, 2.5, 5.5):
                cells = [run_cell(seed, trials, n_views, 21, a, rate, 20, s) for s in qk.SHAPES]
                print(f"| {n_views} | {rate:g} | +-{a} | {cells[0][0]:.3f} | {cells[1][0]:.3f} | "
                      f"{cells[0][2]:.3f} | {cells[1][2]:.3f} |")


def run_qk(args):
    header = ("| {} | paper | ours: mean residual | ours: median | ours: noise-free midpoints |\n"
              "| --- | --- | --- | --- | --- |")
    for name, table, rate in (("Table I (points per segment = length in px)", PAPER_TABLE_I, 1.0),
                              ("Table II (points = length / 4)", PAPER_TABLE_II, 0.25)):
        print(f"\n{name}, 21 lines, 3 views, {args.trials} scenes per row\n")
        print(header.format("noise (uniform, px)"))
        for a, paper in table.items():
            m, med, acc = run_cell(args.seed, args.trials, 3, 21, a, rate)
            print(f"| +-{a} | {paper} | {m:.3f} | {med:.3f} | {acc:.3f} |")
    run_table_iii(args.seed, args.trials)
    run_shapes(args.seed, args.trials)
    print(f"\nBeyond the paper: n-view factorisation, 21 lines, +-1.5 px, points = length / 4, "
          f"{args.trials} scenes per row\n")
    print("| views | refine iterations | mean residual | median | noise-free midpoints |\n"
          "| --- | --- | --- | --- | --- |")
    for n_views in (4, 8, 16):
        for refine in (0, 20):
            m, med, acc = run_cell(args.seed, args.trials, n_views, 21, 1.5, 0.25, refine)
            print(f"| {n_views} | {refine} | {m:.3f} | {med:.3f} | {acc:.3f} |")



def orthographic_tracks(rng, n_views, n_points, sigma):
    """Points in a 100-unit cube, orthographic cameras turning ~20 deg (random axes), as the
    Tomasi-Kanade tests; returns (uv (n_views, n_points, 2) with noise, true points)."""
    X = rng.uniform(-50, 50, (n_points, 3))
    R = Rotation.from_rotvec(rng.normal(0, 0.35, (n_views, 3))).as_matrix()
    uv = np.einsum("fij,pj->fpi", R[:, :2], X) + rng.uniform(200, 300, (n_views, 1, 2))
    return uv + rng.normal(0, sigma, uv.shape), X


def run_tk_missing(seed, trials):
    """Tomasi-Kanade with missing points: random dropouts (10 views, 50 points) and turntable-like
    bands (each point seen in w consecutive of 16 views, 60 points), 1 px Gaussian noise and none."""
    from reconstruct.geometry.align import align_similarity
    from reconstruct.scan.factorization.tomasi_kanade import tomasi_kanade
    print(f"\nTomasi-Kanade with missing points, {trials} scenes per row: mean 3D RMS after the "
          "best similarity (object of size 100), mean estimated sigma, median alternations, "
          "scenes not converged\n")
    print("| visibility | missing | 3D RMS, 0 px | 3D RMS, 1 px | sigma estimate, 1 px | "
          "alternations, 1 px | not converged |\n| --- | --- | --- | --- | --- | --- | --- |")
    cases = [("random", p) for p in (0.0, 0.2, 0.4, 0.6)] + [("bands", w) for w in (12, 8, 6)]
    for kind, value in cases:
        rng = np.random.default_rng(seed)
        err, sig, its, bad, frac = {0.0: [], 1.0: []}, [], [], 0, []
        for _ in range(trials):
            n_views, n_points = (10, 50) if kind == "random" else (16, 60)
            if kind == "random":
                seen = rng.uniform(size=(n_views, n_points)) >= value
                seen[:, seen.sum(axis=0) < 2] = True
            else:
                start = rng.permutation(np.arange(n_points) * (n_views - value + 1) // n_points)
                f = np.arange(n_views)[:, None]
                seen = (f >= start) & (f < start + value)
            frac.append(1 - seen.mean())
            state = rng.bit_generator.state
            for sigma in (0.0, 1.0):
                rng.bit_generator.state = state        # the same scene with and without noise
                uv, X = orthographic_tracks(rng, n_views, n_points, sigma)
                res = tomasi_kanade(np.where(seen[..., None], uv, np.nan))
                err[sigma].append(align_similarity(res.points, X, allow_reflection=True).rms)
                if sigma:
                    sig.append(res.sigma_px)
                    its.append(res.alternations)
                    bad += res.status == "not_converged"
        label = "random" if kind == "random" else f"bands of {value} of 16 views"
        print(f"| {label} | {np.mean(frac):.2f} | {np.mean(err[0.0]):.2g} | "
              f"{np.mean(err[1.0]):.3f} | {np.mean(sig):.3f} | {np.median(its):g} | {bad} |")


def run_qk_missing(seed, trials):
    """The line factorisation with lines missing from some views: the tables' scenes over 8 views
    (21 lines, +-1.5 px, points = length / 4), each (view, line) dropped with a probability."""
    print(f"\nQuan-Kanade with missing lines, 8 views, 21 lines, {trials} scenes per row: camera "
          "misfit up to an affine map (noise-free), mean residual on the segments seen and "
          "noise-free-midpoint distance in every view (+-1.5 px), scenes whose sub-block start "
          "was kept\n")
    print("| dropped | missing | camera misfit, 0 px (max) | residual, +-1.5 px | noise-free "
          "midpoints, +-1.5 px | sub-block start kept |\n| --- | --- | --- | --- | --- | --- |")
    for fraction in (0.0, 0.15, 0.3):
        rng = np.random.default_rng(seed)
        frac, misfit, res, acc, kept = [], [], [], [], 0
        for _ in range(trials):
            cams = affine_cameras(rng, 8)
            truth = segments_in_cube(rng, cams, 21)
            miss = rng.uniform(size=(8, 21)) < fraction
            miss[:, (~miss).sum(axis=0) < 3] = False
            while (~miss).sum(axis=1).min() < 7:           # every view sees 7 lines
                miss[np.argmin((~miss).sum(axis=1))] = False
            frac.append(miss.mean())
            exact = np.where(miss[..., None, None], np.nan, truth)
            misfit.append(affine_misfit(qk.quan_kanade(exact).cameras, cams))
            measured = np.where(miss[..., None, None], np.nan, perturb(rng, truth, 1.5, 0.25))
            rec = qk.quan_kanade(measured)
            r, a = errors(rec, measured, truth)     # accuracy in every view, seen or not
            res.append(r)
            acc.append(a)
            kept += "sub-block" in rec.message
        print(f"| {fraction:g} | {np.mean(frac):.2f} | {np.max(misfit):.1e} | {np.mean(res):.3f} | "
              f"{np.mean(acc):.3f} | {kept}/{trials} |")


def affine_misfit(cams_est, cams_true):
    """Max relative misfit of ``cams_est = cams_true o (affine map of space)``."""
    A = np.concatenate([cams_true.reshape(-1, 4), [[0, 0, 0, 1.0]]])
    B = np.concatenate([cams_est.reshape(-1, 4), [[0, 0, 0, 1.0]]])
    H = np.linalg.lstsq(A, B, rcond=None)[0]
    return np.abs(A @ H - B).max() / np.abs(B).max()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=50, help="random scenes per cell")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--part", choices=("qk", "missing", "ow", "ow-bas-relief", "ow-direct",
                                           "ow-projective", "all"), default="all")
    args = parser.parse_args(argv)
    if args.trials < 1:
        print("error: --trials must be >= 1", file=sys.stderr)
        return 2
    if args.part in ("qk", "all"):
        run_qk(args)
    if args.part in ("missing", "all"):
        run_tk_missing(args.seed, args.trials)
        run_qk_missing(args.seed, args.trials)
    if args.part in ("ow", "all"):
        run_ow(args.seed, args.trials)
    if args.part in ("ow-bas-relief", "all"):
        run_ow(args.seed, args.trials, bas_relief=True)
    if args.part in ("ow-direct", "all"):
        run_ow_direct(args.seed, args.trials)
    if args.part in ("ow-projective", "all"):
        run_ow_projective(args.seed, args.trials)
    return 0

if __name__ == "__main__":
    sys.exit(main())
