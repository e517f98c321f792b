"""The real-data suite of ``turntable-scan`` (issue 14): every real sequence of ``../shared/realdata``
run as a new user would, one table row per run, scored against the sequence's own truth.

Each row runs the command (``python -m reconstruct.scan.cli``, a subprocess: the exit status is the
command's) on a ``tracks.csv`` / ``segments.csv`` and reads back ``scan.json``. Image rows are
tracked once with the command's own trackers (``reconstruct.scan.cli.track_images``, default options) and the
tracks cached outside the repository (``--cache``, default ``$TURNTABLE_REALDATA_CACHE`` or
``~/.cache/turntable-sfm/realdata``): tracking the 48 ring images takes minutes on this machine, the
scans seconds to a minute.

    python bench/realdata.py tracks                  # cache the trackers' tracks (slow, once)
    python bench/realdata.py run --json /tmp/realdata.json [--rows ring24]
    python bench/realdata.py table --json /tmp/realdata.json

Truth (PROVENANCE.txt of each set):

* ``oxford_dinosaur``: the turntable steps of Oxford's 36 camera matrices (``inv(M_i) M_{i+1}`` a
  rotation about z); no 3D. Run without a calibration (the camera guessed and refined): Oxford's K
  is not metric.
* ``middlebury_dino_ring``: K, R, t of all 48 views. The turntable frame: z along the ring's axis
  (the normal of the camera centres' circle, pointing so the camera looks down), origin the point of
  the axis nearest every optical axis; the angle of view j is that of ``R_cam_table^T R_j
  R_world_table`` about z. ``calib.json`` of view 0 with ``f = (fx + fy) / 2`` (square pixels, the
  P1/P2 camera; fx 3310.4, fy 3325.5 are 0.46 % apart, 1.5 px at the image's edge), and rows
  ``calib fx!=fy`` with the gantry's own K (OpenCV's projection in the scan).
* ``oxford_merton1``: VGG's cameras and 3D points and lines; ``calib.json`` of view 0 (K by RQ, f the
  mean of its two focal lengths, the world frame as the table frame), free motion.

A row is **wrong** when a reported step between two frames with an angle is off by more than 3 of
its reported standard deviations (the two frames' sigmas in quadrature; 0 when none) and by more than
0.5 deg (the issue's bar; the total turn is reported beside), or the 3D error after the best similarity exceeds 5 % of the
true structure's size (RMS radius; lines: the endpoints' distance to the true 3D lines). The sense
of rotation is a convention of the axis direction: steps are compared after the sign that matches the
true total turn. A row is **correct** when it exits 0 and is not wrong.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REALDATA = ROOT.parent / "shared" / "realdata"
DINO = REALDATA / "oxford_dinosaur"
RING = REALDATA / "middlebury_dino_ring"
MERTON = REALDATA / "oxford_merton1"
#: the bar of issue 14: a step more than this many reported sigmas AND this many degrees off is wrong
WRONG_SIGMAS, WRONG_DEG = 3.0, 0.5
#: a 3D error above this fraction of the true size is wrong
WRONG_3D_REL = 0.05


def default_cache() -> Path:
    return Path(os.environ.get("TURNTABLE_REALDATA_CACHE",
                               Path.home() / ".cache" / "turntable-sfm" / "realdata"))


# -- the data sets ---------------------------------------------------------------------------------

def dino_tracks():
    """Oxford's ``viff.xy`` as Tracks (this copy stores (row, column): returned as (u, v))."""
    from reconstruct.features.tracks import Tracks
    a = np.loadtxt(DINO / "viff.xy")
    track, frame = np.nonzero(a[:, 0::2] >= 0)
    return Tracks(frame.astype(np.int64), track.astype(np.int64),
                  np.c_[a[track, 2 * frame + 1], a[track, 2 * frame]])


def dino_truth_deg() -> np.ndarray:
    """``(36,)`` turntable angles of Oxford's cameras, degrees, frame 0 at 0."""
    from scipy.io import loadmat
    P = loadmat(DINO / "dino_Ps_original_oxford.mat")["P"]
    M = [P[0, i][:, :3] for i in range(P.shape[1])]
    steps = [np.degrees(np.arctan2(*(np.linalg.inv(M[i]) @ M[i + 1])[[1, 0], 0])) for i in range(len(M) - 1)]
    return np.r_[0.0, np.cumsum(steps)]


def ring_cameras():
    """``(names, K (3, 3), R (48, 3, 3), t (48, 3))`` of the Middlebury ring (one K for all)."""
    names, R, t, K = [], [], [], None
    for line in (RING / "dino_ring_par.txt").read_text().split("\n"):
        parts = line.split()
        if len(parts) != 22:
            continue
        v = np.array(parts[1:], dtype=float)
        names.append(parts[0])
        K = v[:9].reshape(3, 3)
        R.append(v[9:18].reshape(3, 3))
        t.append(v[18:21])
    return names, K, np.array(R), np.array(t)


def ring_table():
    """``(R_world_table (3, 3), origin_world (3,))`` of the ring's turntable frame (module doc)."""
    _, _, R, t = ring_cameras()
    centres = -np.einsum("jba,jb->ja", R, t)
    mean = centres.mean(0)
    e1, e2, axis = np.linalg.svd(centres - mean)[2]
    # the circle's centre (Kasa's algebraic fit in the plane: the views are not spread evenly)
    u, v = (centres - mean) @ e1, (centres - mean) @ e2
    cu, cv, _ = np.linalg.lstsq(np.c_[2 * u, 2 * v, np.ones_like(u)], u ** 2 + v ** 2, rcond=None)[0]
    mean = mean + cu * e1 + cv * e2
    look = R[:, 2, :]                                   # optical axes in the world
    if np.mean(look @ axis) > 0:                        # z up: the camera looks down onto the table
        axis = -axis
    # the point on the axis nearest every optical axis (least squares over the axis parameter)
    A, b = [], []
    for c, d in zip(centres, look):
        Q = np.eye(3) - np.outer(d, d)
        A.append(Q @ axis)
        b.append(Q @ (c - mean))
    s = np.linalg.lstsq(np.concatenate(A)[:, None], np.concatenate(b), rcond=None)[0][0]
    origin = mean + s * axis
    x = np.cross([0.0, 0.0, 1.0], axis) if abs(axis[2]) < 0.9 else np.cross([1.0, 0.0, 0.0], axis)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(axis, x), axis], axis=1), origin


def ring_calib(exact: bool = False) -> dict:
    """The ring's ``calib.json`` for view 0: square pixels ``f = (fx + fy) / 2`` (module doc), or
    with ``exact`` the gantry's own ``fx != fy`` (the scan then projects with OpenCV's model)."""
    from reconstruct.geometry.rotations import quat_from_matrix
    _, K, R, t = ring_cameras()
    R_wt, o = ring_table()
    R_ct = R[0] @ R_wt
    f = 0.5 * (K[0, 0] + K[1, 1])
    fx, fy = (K[0, 0], K[1, 1]) if exact else (f, f)
    return {"K": [[fx, 0.0, K[0, 2]], [0.0, fy, K[1, 2]], [0.0, 0.0, 1.0]], "dist": [0.0] * 5,
            "q_cam_table": quat_from_matrix(R_ct).tolist(), "t": (R[0] @ o + t[0]).tolist(),
            "image_size": [640, 480]}


def ring_truth_deg() -> np.ndarray:
    """``(48,)`` turntable angles of the ring's views, degrees, view 0 at 0, unwrapped."""
    _, _, R, _ = ring_cameras()
    R_wt, _ = ring_table()
    R_ct = R[0] @ R_wt
    M = np.einsum("ba,jbc,cd->jad", R_ct, R, R_wt)     # Rz(theta_j) = R_ct^T R_j R_wt
    return np.degrees(np.unwrap(np.arctan2(M[:, 1, 0], M[:, 0, 0])))


def merton_P() -> list:
    return [np.loadtxt(MERTON / "2D" / f"00{k}.P") for k in (1, 2, 3)]


def merton_calib() -> dict:
    """``calib.json`` of Merton's view 0: K by RQ (f the mean of its two focal lengths), the world
    frame as the table frame."""
    import cv2
    from reconstruct.geometry.rotations import quat_from_matrix
    K, R, C = cv2.decomposeProjectionMatrix(merton_P()[0])[:3]
    K = K / K[2, 2]
    C = C[:3, 0] / C[3, 0]
    f = 0.5 * (K[0, 0] + K[1, 1])
    return {"K": [[f, 0.0, K[0, 2]], [0.0, f, K[1, 2]], [0.0, 0.0, 1.0]], "dist": [0.0] * 5,
            "q_cam_table": quat_from_matrix(R).tolist(), "t": (-R @ C).tolist(), "image_size": [1024, 768]}


def _nview(name: str) -> np.ndarray:
    rows = [line.split() for line in (MERTON / "2D" / name).read_text().split("\n") if line.strip()]
    return np.array([[-1 if v == "*" else int(v) for v in r] for r in rows])


def merton_tracks():
    """VGG's matched corners as Tracks (track = row of ``nview-corners`` = row of ``p3d``)."""
    from reconstruct.features.tracks import Tracks
    idx = _nview("nview-corners")
    corners = [np.loadtxt(MERTON / "2D" / f"00{k}.corners") for k in (1, 2, 3)]
    track, frame = np.nonzero(idx >= 0)
    uv = np.array([corners[f][idx[t, f]] for t, f in zip(track, frame)])
    return Tracks(frame.astype(np.int64), track.astype(np.int64), uv)


def merton_segments():
    """VGG's matched line segments as Segments (segment = row of ``nview-lines`` = row of ``l3d``)."""
    from reconstruct.features.tracks import Segments
    idx = _nview("nview-lines")
    lines = [np.loadtxt(MERTON / "2D" / f"00{k}.lines") for k in (1, 2, 3)]
    seg, frame = np.nonzero(idx >= 0)
    a = np.array([lines[f][idx[s, f]] for s, f in zip(seg, frame)])
    return Segments(frame.astype(np.int64), seg.astype(np.int64), a[:, :2], a[:, 2:])


def merton_truth():
    """``(points (717, 3), lines (295, 2, 3))`` of VGG's reconstruction."""
    return np.loadtxt(MERTON / "3D" / "p3d"), np.loadtxt(MERTON / "3D" / "l3d").reshape(-1, 2, 3)


# -- cached tracker tracks -------------------------------------------------------------------------

#: image sequences tracked for the suite: name -> (folder, every k-th image)
SEQUENCES = {"dino": (DINO / "images", 1), "ring48": (RING / "images", 1), "ring24": (RING / "images", 2)}


def tracks_path(cache: Path, sequence: str, tracker: str) -> Path:
    return cache / f"{sequence}-{tracker}.csv"


def cache_tracks(cache: Path, sequence: str, tracker: str) -> Path:
    """Track ``sequence`` with the command's ``tracker`` (default options) into the cache, once."""
    from reconstruct.features.images import list_images, read_images
    from reconstruct.scan.cli import track_images
    from reconstruct.features.tracks import write_tracks
    path = tracks_path(cache, sequence, tracker)
    if path.is_file():
        return path
    folder, every = SEQUENCES[sequence]
    images = read_images(list_images(folder)[::every], eight_bit=True)
    t0 = time.perf_counter()
    tracks = track_images(images, tracker, False, folder)
    cache.mkdir(parents=True, exist_ok=True)
    write_tracks(path, tracks)
    print(f"{sequence} {tracker}: {tracks.n_tracks} tracks, {len(tracks)} observations, "
          f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return path


def write_inputs(cache: Path) -> None:
    """The non-image inputs (dinosaur and Merton files, calibrations) into the cache."""
    from reconstruct.features.tracks import write_segments, write_tracks
    cache.mkdir(parents=True, exist_ok=True)
    if DINO.is_dir() and not (cache / "dino-oxford.csv").is_file():
        write_tracks(cache / "dino-oxford.csv", dino_tracks())
    if RING.is_dir():
        (cache / "ring-calib.json").write_text(json.dumps(ring_calib(), indent=1))
        (cache / "ring-calib-exact.json").write_text(json.dumps(ring_calib(exact=True), indent=1))
    if MERTON.is_dir():
        (cache / "merton-calib.json").write_text(json.dumps(merton_calib(), indent=1))
        write_tracks(cache / "merton-points.csv", merton_tracks())
        write_segments(cache / "merton-lines.csv", merton_segments())


# -- rows ------------------------------------------------------------------------------------------

def rows() -> list[dict]:
    """Every row of the table: ``name``, ``truth`` ("dino", "ring48", "ring24", "merton"),
    ``tracks`` (a cache file or None), ``segments``, ``args`` (the command's options)."""
    out = []
    dino_size = ["--image-size", "720x576"]
    out.append(dict(name="dino oxford-tracks guess", truth="dino", tracks="dino-oxford.csv", args=dino_size))
    for tr in ("monotonicity", "klt"):
        out.append(dict(name=f"dino {tr} guess", truth="dino", tracks=f"dino-{tr}.csv", args=dino_size))
    for seq in ("ring48", "ring24"):
        for tr in ("monotonicity", "klt"):
            base = dict(truth=seq, tracks=f"{seq}-{tr}.csv")
            out.append(dict(base, name=f"{seq} {tr} calib turntable", args=["--calibration", "ring-calib.json"]))
            out.append(dict(base, name=f"{seq} {tr} calib fx!=fy turntable",
                            args=["--calibration", "ring-calib-exact.json"]))
            out.append(dict(base, name=f"{seq} {tr} calib free",
                            args=["--calibration", "ring-calib.json", "--mode", "free"]))
            out.append(dict(base, name=f"{seq} {tr} guess turntable", args=["--image-size", "640x480"]))
    calib = ["--calibration", "merton-calib.json", "--mode", "free"]
    out.append(dict(name="merton points free", truth="merton", tracks="merton-points.csv", args=calib))
    out.append(dict(name="merton lines free", truth="merton", segments="merton-lines.csv", args=calib))
    out.append(dict(name="merton both free", truth="merton", tracks="merton-points.csv",
                    segments="merton-lines.csv", args=calib))
    for r in out:
        r.setdefault("tracks", None)
        r.setdefault("segments", None)
    return out


def available(row: dict, cache: Path) -> bool:
    files = [row["tracks"], row["segments"]] + [a for a in row["args"] if a.endswith(".json")]
    return all((cache / f).is_file() for f in files if f)


def run_row(row: dict, cache: Path, python: str = sys.executable, timeout_s: float = 1800) -> dict:
    """Run one row's command; ``{exit, stderr, scan (scan.json or None), seconds}``."""
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch) / "scan"
        argv = [python, "-m", "reconstruct.scan.cli"]
        if row["tracks"]:
            argv.append(str(cache / row["tracks"]))
        if row["segments"]:
            argv += ["--segments", str(cache / row["segments"])]
        argv += [str(cache / a) if a.endswith(".json") else a for a in row["args"]]
        argv += ["--out", str(out), "--quiet"]
        env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1")
        t0 = time.perf_counter()
        try:
            p = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=timeout_s)
            code, err = p.returncode, p.stderr.strip().splitlines()
        except subprocess.TimeoutExpired:
            code, err = None, [f"timeout after {timeout_s:g} s"]
        scan_path = out / "scan.json"
        scan = json.loads(scan_path.read_text()) if scan_path.is_file() else None
    return {"exit": code, "stderr": err[-1] if err else "", "scan": scan,
            "seconds": time.perf_counter() - t0}


# -- scoring ---------------------------------------------------------------------------------------

def truth_angles_deg(kind: str) -> np.ndarray | None:
    if kind == "dino":
        return dino_truth_deg()
    if kind == "ring48":
        return ring_truth_deg()
    if kind == "ring24":
        return ring_truth_deg()[::2]
    return None


def score_angles(angles, sigmas, truth_deg) -> dict:
    """Steps between consecutive frames with an angle against the truth.

    Parameters
    ----------
    angles, sigmas : per frame id, degrees (None: no angle / no sigma).
    truth_deg : (n_frames,) true angles, degrees.

    Returns
    -------
    dict: ``frames_with_angle``, ``step_err_rms``/``step_err_max`` (deg), ``worst_step_sigmas`` (the
    largest step error over its reported sigma), ``turn`` / ``true_turn`` (deg, first to last frame
    with an angle), ``wrong_steps`` (steps off by > 3 sigma and > 0.5 deg), ``wrong`` (any such).
    """
    have = [j for j, a in enumerate(angles) if a is not None and j < len(truth_deg)]
    if len(have) < 2:
        return {"frames_with_angle": len(have), "wrong": False}
    a = np.array([angles[j] for j in have])
    s = np.array([0.0 if not sigmas or sigmas[j] is None else sigmas[j] for j in have])
    t = truth_deg[have]
    sign = 1.0 if (a[-1] - a[0]) * (t[-1] - t[0]) >= 0 else -1.0
    err = sign * np.diff(a) - np.diff(t)
    sig = np.hypot(s[1:], s[:-1])
    bad = (np.abs(err) > WRONG_SIGMAS * sig) & (np.abs(err) > WRONG_DEG)
    ratio = np.abs(err) / np.maximum(sig, 1e-12)
    return {"frames_with_angle": len(have), "step_err_rms": float(np.sqrt(np.mean(err ** 2))),
            "step_err_max": float(np.abs(err).max()), "worst_step_sigmas": float(ratio.max()),
            "turn": float(sign * (a[-1] - a[0])), "true_turn": float(t[-1] - t[0]),
            "wrong_steps": int(bad.sum()), "wrong": bool(bad.any())}


def _line_distances(X: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """``(n, 2)`` distances of segment endpoints ``X (n, 2, 3)`` from the 3D lines ``(n, 2, 3)``."""
    d = lines[:, 1] - lines[:, 0]
    d /= np.linalg.norm(d, axis=1)[:, None]
    v = X - lines[:, None, 0]
    return np.linalg.norm(v - np.einsum("nkc,nc->nk", v, d)[..., None] * d[:, None], axis=2)


def score_3d(scan: dict) -> dict:
    """Merton: 3D errors after the best similarity, in % of the true size (RMS radius of p3d).

    Points: to their true points. Segments: each endpoint's distance to its true 3D line, after a
    similarity fitted (with the points, when there are some) and refined by point-to-line ICP."""
    from reconstruct.geometry.align import align_similarity, apply_homogeneous
    P, L = merton_truth()
    size = float(np.sqrt(np.mean(np.sum((P - P.mean(0)) ** 2, axis=1))))
    pts = {p["track"]: p["xyz"] for p in scan.get("points") or []}
    segs = {s["segment"]: (s["xyz1"], s["xyz2"]) for s in scan.get("segments") or []}
    out = {}
    X_src, X_dst = [], []
    if pts:
        ids = np.array(sorted(pts))
        X, Y = np.array([pts[i] for i in ids]), P[ids]
        al = align_similarity(X, Y)
        out["err3d_points_pct"] = 100 * al.rms / size
        X_src.append(X)
        X_dst.append(Y)
    if segs:
        ids = np.array(sorted(segs))
        X, T = np.array([segs[i] for i in ids]), L[ids]
        src = np.concatenate(X_src + [X.reshape(-1, 3)])
        dst = np.concatenate(X_dst + [T.reshape(-1, 3)])     # start: endpoints to VGG's endpoints
        for _ in range(20):
            al = align_similarity(src, dst)
            Xa = apply_homogeneous(al.matrix, X.reshape(-1, 3)).reshape(-1, 2, 3)
            d = T[:, 1] - T[:, 0]
            d /= np.linalg.norm(d, axis=1)[:, None]
            v = Xa - T[:, None, 0]
            foot = T[:, None, 0] + np.einsum("nkc,nc->nk", v, d)[..., None] * d[:, None]
            dst = np.concatenate(X_dst + [foot.reshape(-1, 3)])
        dist = _line_distances(apply_homogeneous(al.matrix, X.reshape(-1, 3)).reshape(-1, 2, 3), T)
        out["err3d_lines_pct"] = 100 * float(np.sqrt(np.mean(dist ** 2))) / size
    return out


def score(row: dict, run: dict) -> dict:
    """The row's table entry: exit, status, reasons, errors, and ``usable``/``wrong``/``correct``."""
    scan = run["scan"]
    out = {"name": row["name"], "exit": run["exit"], "seconds": round(run["seconds"], 1),
           "stderr": run["stderr"]}
    if scan is None:
        out.update(status=None, usable=False, wrong=False, correct=False)
        return out
    out.update(status=scan.get("status"), usable=bool(scan.get("usable")) and run["exit"] == 0,
               rms_px=scan.get("rms_px"))
    verdict = scan.get("verdict") or {}
    out["reasons"] = verdict.get("reasons")
    out["figures"] = {k: v for k, v in (verdict.get("figures") or {}).items() if k != "steps"}
    truth = truth_angles_deg(row["truth"])
    wrong = False
    if truth is not None and scan.get("angles_deg"):
        sig = (scan.get("sigma") or {}).get("angles_deg")
        s = score_angles(scan["angles_deg"], sig, truth)
        out.update(s)
        wrong = s["wrong"]
    if row["truth"] == "merton":
        e = score_3d(scan)
        out.update(e)
        wrong = any(v > 100 * WRONG_3D_REL for v in e.values())
    out["wrong"] = bool(wrong)
    out["correct"] = out["usable"] and not wrong
    return out


# -- commands --------------------------------------------------------------------------------------

def fmt(v, spec=".3g"):
    return "—" if v is None else format(v, spec) if isinstance(v, float) else str(v)


def table(results: list[dict]) -> str:
    head = ("| row | exit | status | usable | wrong | frames with angle | step error RMS / max (deg) "
            "| worst step / sigma | turn (true) deg | 3D error % (points / lines) | RMS px |")
    lines = [head, "| " + " | ".join(["---"] * (head.count("|") - 1)) + " |"]
    for r in results:
        steps = (f"{fmt(r.get('step_err_rms'))} / {fmt(r.get('step_err_max'))}"
                 if "step_err_rms" in r else "—")
        turn = f"{fmt(r.get('turn'), '.1f')} ({fmt(r.get('true_turn'), '.1f')})" if "turn" in r else "—"
        e3 = (f"{fmt(r.get('err3d_points_pct'))} / {fmt(r.get('err3d_lines_pct'))}"
              if r.get("err3d_points_pct") is not None or r.get("err3d_lines_pct") is not None else "—")
        wrong = "**WRONG**" if r["wrong"] and r["usable"] else ("wrong" if r["wrong"] else "")
        lines.append(f"| {r['name']} | {r['exit']} | {fmt(r.get('status'))} | {'yes' if r['usable'] else 'no'} "
                     f"| {wrong} | {fmt(r.get('frames_with_angle'))} | {steps} | "
                     f"{fmt(r.get('worst_step_sigmas'), '.2g')} | {turn} | {e3} | {fmt(r.get('rms_px'))} |")
    n = len(results)
    exit0 = sum(r["exit"] == 0 for r in results)
    uw = sum(r["usable"] and r["wrong"] for r in results)
    ok = sum(r["correct"] for r in results)
    lines.append("")
    lines.append(f"{n} rows: {exit0} exit 0, {uw} usable and wrong, {ok} correct (usable and right).")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("command", choices=("tracks", "run", "table"))
    ap.add_argument("--cache", type=Path, default=default_cache())
    ap.add_argument("--rows", nargs="*", default=None, help="run only rows whose name contains one of these")
    ap.add_argument("--json", type=Path, help="results file (run: written; table: read)")
    args = ap.parse_args(argv)
    if not REALDATA.is_dir():
        sys.exit(f"bench/realdata.py: {REALDATA} is absent")
    if args.command == "tracks":
        write_inputs(args.cache)
        for seq in SEQUENCES:
            for tracker in ("monotonicity", "klt"):
                cache_tracks(args.cache, seq, tracker)
        return
    if args.command == "table":
        results = json.loads(args.json.read_text())
        for r in results:          # scored again from the stored errors (the bar may have changed)
            r["wrong"] = bool(r.get("wrong_steps", 0)) or any(
                (r.get(k) or 0) > 100 * WRONG_3D_REL for k in ("err3d_points_pct", "err3d_lines_pct"))
            r["correct"] = r["usable"] and not r["wrong"]
        print(table(results))
        return
    write_inputs(args.cache)
    results = []
    for row in rows():
        if args.rows and not any(k in row["name"] for k in args.rows):
            continue
        if not available(row, args.cache):
            print(f"{row['name']}: inputs not cached (bench/realdata.py tracks)", file=sys.stderr)
            continue
        r = score(row, run_row(row, args.cache))
        print(json.dumps({k: v for k, v in r.items()}), file=sys.stderr)
        results.append(r)
        if args.json:
            args.json.write_text(json.dumps(results, indent=1))
    print(table(results))


if __name__ == "__main__":
    main()
