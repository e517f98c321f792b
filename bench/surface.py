"""Surface accuracy against the simulator's true solids: the sparse points' convex hull and the
visual hull of the segmented silhouettes, in the same run.

For each textured preset (sphere, cube, can), 72 frames of 5 deg are rendered, tracked with the
monotonicity tracker and reconstructed with the true camera and loop closure (as
``turntable-scan --calibration`` does); the surfaces are moved onto the truth by the best similarity of the tracks that follow a
true blob, and measured both ways as % of the object's size (sphere diameter, cube side, can
diameter):

* ``to truth``: distance of points sampled uniformly on the surface from the true surface (exact);
* ``from truth``: distance of points sampled on the true surface from the surface (through 200k
  samples of it: adds at most their spacing, ~0.1 % of the size).

    OPENBLAS_NUM_THREADS=1 python bench/surface.py [--frames 72] [--shapes sphere cube can]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from reconstruct.geometry.align import apply_homogeneous, align_similarity
from reconstruct.scan.cli import truth_for_tracker
from reconstruct.scan.loop import reconstruct_closed
from reconstruct.geometry.rig import Camera
from reconstruct.scan.options import SfmOptions
from reconstruct.scan.surface import ViewCameras, result_seeds, segment_object, temporal_range, visual_hull
from reconstruct.features.tracking import track_monotonicity
from turntable_sim.presets import build_rig, resolve, simulate
from turntable_sim.render import ray_solid
from turntable_sim.scenes import Shape
from turntable_sim.simulate import Randomness

N_SAMPLES = 20000


def distances_pct(mesh: trimesh.Trimesh, shape: Shape, rng) -> dict:
    """Mean and 95th percentile of both distances, % of ``shape.size``."""
    on_mesh, _ = trimesh.sample.sample_surface(mesh, N_SAMPLES, seed=int(rng.integers(1 << 30)))
    to_truth = shape.surface_distance(on_mesh)
    dense, _ = trimesh.sample.sample_surface(mesh, 200000, seed=int(rng.integers(1 << 30)))
    from_truth, _ = cKDTree(dense).query(shape.sample_surface(N_SAMPLES, rng))
    pct = 100.0 / shape.size
    return {"to_mean": pct * to_truth.mean(), "to_p95": pct * np.percentile(to_truth, 95),
            "from_mean": pct * from_truth.mean(), "from_p95": pct * np.percentile(from_truth, 95)}


def true_masks(kind: str, frames: int, seed: int, shape: Shape) -> list[np.ndarray]:
    """The exact silhouettes (ray through each pixel centre hits the solid) of the simulation."""
    rig = build_rig(resolve("object", f"textured-{kind}", frames=frames, step_deg=360.0 / frames,
                            seed=seed), Randomness(seed))
    W, H = rig.image_size
    uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.linalg.solve(rig.K, np.stack([uu.ravel(), vv.ravel(), np.ones(W * H)]))
    out = []
    for j in range(rig.n_frames):
        R, t = rig.pose_cam_obj(j)
        d = R.T @ rays
        lam = ray_solid(shape, -R.T @ t, d[0], d[1], d[2])[0]
        out.append(np.isfinite(lam).reshape(H, W))
    return out


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sum(a & b) / np.sum(a | b))


def run_case(kind: str, frames: int, seed: int) -> list[dict]:
    sim = simulate("object", f"textured-{kind}", frames=frames, step_deg=360.0 / frames, seed=seed)
    truth = sim.truth
    shape = Shape(truth["shape"]["kind"], truth["shape"]["size"], truth["shape"].get("height", 0.0))
    tracking = track_monotonicity(sim.images)
    result, _ = reconstruct_closed(tracking.tracks, Camera.from_calib_json(truth), SfmOptions(),
                                   images=sim.images)
    if not result.usable:
        return [{"shape": kind, "surface": "scan not usable", "status": result.status}]
    true_xyz = truth_for_tracker(tracking.tracks, truth, np.array(truth["points"]))[result.track_ids]
    known = np.isfinite(true_xyz[:, 0])
    to_truth = align_similarity(result.points_xyz[known], true_xyz[known]).matrix
    rng = np.random.default_rng(seed)
    rows = []
    hull = trimesh.PointCloud(result.points_xyz).convex_hull
    rows.append({"surface": "convex hull of the points", **distances_pct(
        trimesh.Trimesh(apply_homogeneous(to_truth, hull.vertices), hull.faces), shape, rng)})
    cameras = ViewCameras.of_result(result)
    t0 = time.perf_counter()
    images = [np.repeat(im[..., None], 3, axis=2) for im in sim.images]
    motion = temporal_range(images)
    masks = [segment_object(im, seeds, motion) for im, seeds in zip(images, result_seeds(result))]
    t_seg = time.perf_counter() - t0
    t0 = time.perf_counter()
    surf = visual_hull(masks, cameras, result.points_xyz)
    t_hull = time.perf_counter() - t0
    mesh = trimesh.Trimesh(apply_homogeneous(to_truth, surf.vertices), surf.faces)
    exact = true_masks(kind, frames, seed, shape)
    worst_iou = min(iou(m, e) for m, e in zip(masks, exact))
    rows.append({"surface": f"visual hull (segmented; worst IoU {worst_iou:.3f})",
                 **distances_pct(mesh, shape, rng), "watertight": mesh.is_watertight,
                 "seconds": f"seg {t_seg:.1f}, hull {t_hull:.1f}", "faces": len(surf.faces)})
    surf = visual_hull(exact, cameras, result.points_xyz)
    mesh = trimesh.Trimesh(apply_homogeneous(to_truth, surf.vertices), surf.faces)
    rows.append({"surface": "visual hull (exact silhouettes)", **distances_pct(mesh, shape, rng),
                 "watertight": mesh.is_watertight})
    for r in rows:
        r["shape"] = kind
        r["points"] = int(result.model.n_points)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=72)
    ap.add_argument("--shapes", nargs="+", default=["sphere", "cube", "can"])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    print("| shape | points | surface | to truth mean / p95 % | from truth mean / p95 % | watertight | time s |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for kind in args.shapes:
        for r in run_case(kind, args.frames, args.seed):
            if "to_mean" not in r:
                print(f"| {r['shape']} | | {r['surface']} ({r['status']}) | | | | |")
                continue
            print(f"| {r['shape']} | {r['points']} | {r['surface']} | {r['to_mean']:.2f} / {r['to_p95']:.2f} | "
                  f"{r['from_mean']:.2f} / {r['from_p95']:.2f} | {r.get('watertight', '')} | "
                  f"{r.get('seconds', '')} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
