"""Loop closure and the visual hull on real turntable data (../shared/realdata).

``dino``: the Oxford dinosaur's tracks (viff.xy, 36 views, no calibration: the camera is estimated
from the default guess, as bench/scan.py dinosaur), closed (reconstruct.scan.loop; tracks input,
so no appearance test), then segmented from its images (GrabCut seeded by each view's tracks) and
carved with the estimated cameras.

``ring``: the Middlebury dino ring (48 views, untextured plaster on black) with its true cameras
(K with fx != fy, R, t per view): silhouettes by GrabCut seeded with the pixels brighter than the
README's threshold (0.19), eroded; the hull inside the README's bounding box grown by its size.

    OPENBLAS_NUM_THREADS=1 python bench/surface_real.py dino|ring [--figure docs/images/X.png]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy import ndimage

from bench.scan import REALDATA, read_viff
from reconstruct.features.colour import read_colour_image
from reconstruct.features.images import list_images
from reconstruct.output.report.render3d import render_views
from reconstruct.scan.loop import reconstruct_closed
from reconstruct.scan.outputs import silhouettes
from reconstruct.geometry.rig import Camera
from reconstruct.scan.options import SfmOptions
from reconstruct.scan.surface import ViewCameras, segment_object, vertex_colours, visual_hull


def render(path, surface, colours, points, axis_point, unit, scale=1.0):
    """Side and top PNGs of the coloured hull (lengths times ``scale`` in ``unit``)."""
    views = {"side": Path(path).with_name(Path(path).stem + "_side.png"),
             "top": Path(path).with_name(Path(path).stem + "_top.png")}
    render_views(views, scale * points, scale * axis_point,
                 mesh=(scale * surface.vertices, surface.faces, colours), unit=unit)
    return [str(p) for p in views.values()]


def dino(args) -> dict:
    folder = REALDATA / "oxford_dinosaur"
    tracks = read_viff(folder / "viff.xy")
    result, loop = reconstruct_closed(tracks, Camera.guess((720, 576)),
                                      SfmOptions(mode="turntable", refine_camera=True))
    if not result.usable:
        return {"status": result.status, "message": result.message}
    angles = result.angles_deg()
    images = [read_colour_image(p) for p in list_images(folder / "images")]
    masks = silhouettes(result, images)
    cameras = ViewCameras.of_result(result)
    surface = visual_hull(masks, cameras, result.points_xyz)
    colours = vertex_colours(surface, [images[int(j)] for j in result.frame_ids], cameras, masks)
    out = {"status": result.status, "points": int(result.model.n_points), "loop": loop.summary(),
           "total_turn_deg": float(abs(angles[-1] - angles[0])), "rms_px": result.rms_px,
           "masks": int(sum(m is not None for m in masks)),
           "surface": surface.summary(surface.mesh().is_watertight)}
    if args.figure:
        out["figures"] = render(args.figure, surface, colours, result.points_xyz,
                                np.asarray(result.model.value(result.params, "c"), float),
                                "arbitrary units")
    return out


def ring_cameras(folder: Path) -> tuple[ViewCameras, list[str]]:
    rows = [ln.split() for ln in (folder / "dino_ring_par.txt").read_text().splitlines()[1:] if ln.strip()]
    K = np.array(rows[0][1:10], float).reshape(3, 3)
    R = np.array([np.array(r[10:19], float).reshape(3, 3) for r in rows])
    t = np.array([np.array(r[19:22], float) for r in rows])
    return ViewCameras(K, np.zeros(5), R, t, (640, 480)), [r[0] for r in rows]


def ring(args) -> dict:
    folder = REALDATA / "middlebury_dino_ring"
    cameras, names = ring_cameras(folder)
    images = [read_colour_image(folder / "images" / n) for n in names]
    masks = []
    for im in images:
        bright = ndimage.binary_erosion(im.max(axis=2) > 0.19 * 255, iterations=3)
        v, u = np.nonzero(bright)
        keep = np.random.default_rng(0).permutation(len(u))[:400]
        masks.append(segment_object(im, np.c_[u[keep], v[keep]]))
    box = np.array([[-0.041897, 0.001126, -0.037845], [0.030897, 0.088227, 0.035495]])
    corners = np.array([[box[i, 0], box[j, 1], box[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    surface = visual_hull(masks, cameras, corners)
    colours = vertex_colours(surface, images, cameras, masks)
    inside = np.all((surface.vertices >= box[0] - 0.005) & (surface.vertices <= box[1] + 0.005), axis=1)
    out = {"views": len(images), "surface": surface.summary(surface.mesh().is_watertight),
           "vertices_within_5mm_of_the_bounding_box": float(inside.mean())}
    if args.figure:
        # the black line is the vertical through the box's centre (the gantry's frame), not the ring's axis
        out["figures"] = render(args.figure, surface, colours, corners, corners.mean(0), "mm", 1000.0)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("dino", "ring"))
    ap.add_argument("--figure", help="PNG path stem for the side and top renders")
    args = ap.parse_args(argv)
    if not REALDATA.is_dir():
        sys.exit(f"bench/surface_real.py: {REALDATA} is absent")
    print(json.dumps(dino(args) if args.what == "dino" else ring(args), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
