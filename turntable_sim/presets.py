"""Named setups and the flat configuration every simulation is built from.

A configuration is a plain dict of the keys in :data:`DEFAULTS`; a preset is a partial dict that
also names its scene. :func:`resolve` layers defaults, preset and overrides; :func:`simulate`
builds the rig, scene and options from a configuration and runs it.
"""

from __future__ import annotations

import numpy as np

from .render import RenderOptions
from .rig import make_rig, uniform_angles_deg
from .scenes import GridSpec, Shape, cube_edge_segments, random_segments, spread_points
from .simulate import (Randomness, Simulation, add_background, simulate_grid, simulate_lines,
                       simulate_object)
from .tracks import TrackOptions

SCENES = ("grid", "object", "lines")

#: Every configuration key with its default value (units in the comments).
DEFAULTS = {
    # sequence and motion
    "frames": 8,                 # number of frames
    "step_deg": 1.0,             # turntable step per frame, degrees
    "start_deg": 0.0,            # angle of frame 0, degrees
    "jitter_deg": 0.0,           # std of Gaussian jitter added to every angle, degrees
    "angles_deg": None,          # explicit list of angles (overrides frames/step/start/jitter)
    "motion": "turntable",       # turntable | general | translation
    "dt": (0.0, 0.0, 0.0),       # per-frame object translation in the table frame (scene units)
    # camera and rig
    "f_px": 900.0,               # focal length, pixels
    "image_size": (640, 480),    # (W, H) pixels
    "pp": None,                  # principal point (cx, cy) pixels; None = image centre
    "dist": (0.0, 0.0, 0.0, 0.0, 0.0),  # OpenCV k1 k2 p1 p2 k3
    "tilt_deg": 135.0,           # rotation angle of R_cam_table = Rx(tilt); 135 = 45 deg above table
    "distance": 1000.0,          # camera to table origin (scene units)
    "c": (0.0, 0.0, 0.0),        # object offset: object point on the axis at the table origin
    "seed": 0,
    # images
    "supersample": 4,
    "blur_px": 0.7,              # Gaussian blur std, pixels
    "image_noise": 2.0,          # sensor noise std, gray levels
    "gradient": 0.15,            # relative illumination change across the image width
    "occlusion": 0.0,            # probability per frame of an occluding rectangle
    "missing": (),               # frame indices without an image
    "missing_prob": 0.0,         # probability per frame (other than 0) of being missing
    # tracks
    "noise": 0.0,                # track noise std, pixels
    "dropout": 0.0,              # probability an observation is dropped
    "outliers": 0.0,             # fraction of observations that are gross outliers
    "visibility": "normal",      # normal | all (object scenes)
    "slide": 0.0,                # segment endpoint slide, fraction of the segment length
    # dot grid
    "rows": 7, "cols": 7, "pitch": 19.0, "dot_diameter": 9.5, "margin": 9.5,
    # object
    "shape": "sphere",           # sphere | cube | can
    "size": 100.0,               # sphere diameter, cube side, can diameter (scene units)
    "height": 120.0,             # can height
    "points": 96,                # texture points on the surface
    "blob_radius": 4.0,          # blob radius on the surface (scene units)
    "background": 0,             # still background features (tracks only, not drawn)
    # lines
    "lines": "cube",             # cube (12 edges + 3 diagonals) | random
    "segments": 15,              # number of random segments
}

INCH_MM = 25.4

PRESETS = {
    "szeliski93-calib": {
        "scene": "grid", "doc": "Table 1: 7x7 grid, 19 mm pitch, 48 frames over 90 deg, distance "
                                "59.4 in, tilt 117.9 deg (27.9 deg above the table), f 1536 px",
        "frames": 48, "step_deg": 90.0 / 48, "f_px": 1536.0, "distance": 59.4 * INCH_MM,
        "tilt_deg": 117.9},
    "szeliski93-sphere": {
        "scene": "object", "doc": "figures 7-10: 96 points on a sphere of diameter 100, 8 frames, "
                                  "1 deg steps, camera 45 deg above the table, sphere 90 px across, "
                                  "all points tracked",
        "frames": 8, "step_deg": 1.0, "shape": "sphere", "size": 100.0, "points": 96,
        "visibility": "all", "f_px": 900.0, "distance": 1000.0, "tilt_deg": 135.0},
    "szeliski93-sphere-general": {
        "scene": "object", "doc": "figure 11a: the sphere test with rotation and translation "
                                  "(1 deg and (0.41, -0.61, 1.22) per frame)",
        "frames": 8, "step_deg": 1.0, "shape": "sphere", "size": 100.0, "points": 96,
        "visibility": "all", "motion": "general", "dt": (0.41, -0.61, 1.22)},
    "szeliski93-sphere-translation": {
        "scene": "object", "doc": "figure 11b: the sphere test under pure translation "
                                  "((0.41, -0.61, 1.22) per frame)",
        "frames": 8, "shape": "sphere", "size": 100.0, "points": 96, "visibility": "all",
        "motion": "translation", "dt": (0.41, -0.61, 1.22)},
    "szeliski93-cube-lines": {
        "scene": "lines", "doc": "figure 12: 15 segments (cube edges and 3 face diagonals), "
                                 "8 frames, 4 deg steps",
        "frames": 8, "step_deg": 4.0, "lines": "cube", "size": 100.0},
    "random-lines": {
        "scene": "lines", "doc": "20 random segments in a ball of diameter 100, 8 frames, 4 deg",
        "frames": 8, "step_deg": 4.0, "lines": "random", "segments": 20, "size": 100.0},
    "textured-sphere": {
        "scene": "object", "doc": "sphere of diameter 100 with 150 blobs, 36 frames of 5 deg, "
                                  "about 200 px across; blobs turn away (visibility normal)",
        "frames": 36, "step_deg": 5.0, "shape": "sphere", "points": 150, "blob_radius": 3.5,
        "f_px": 2000.0},
    "textured-cube": {
        "scene": "object", "doc": "cube of side 100 with 150 blobs, 36 frames of 5 deg",
        "frames": 36, "step_deg": 5.0, "shape": "cube", "points": 150, "blob_radius": 3.5,
        "f_px": 1400.0},
    "textured-can": {
        "scene": "object", "doc": "can of diameter 100 and height 120 with 150 blobs, 36 frames "
                                  "of 5 deg",
        "frames": 36, "step_deg": 5.0, "shape": "can", "points": 150, "blob_radius": 3.5,
        "height": 120.0, "f_px": 1400.0},
}

DEFAULT_PRESET = {"grid": "szeliski93-calib", "object": "szeliski93-sphere",
                  "lines": "szeliski93-cube-lines"}


def resolve(scene: str, preset: str | None = None, **overrides) -> dict:
    """Defaults, then the preset (default: the scene's paper preset), then ``overrides``
    (keys of :data:`DEFAULTS`; None values are ignored)."""
    if scene not in SCENES:
        raise ValueError(f"scene must be one of {SCENES}, got {scene!r}")
    name = preset or DEFAULT_PRESET[scene]
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    p = PRESETS[name]
    if p["scene"] != scene:
        raise ValueError(f"preset {name!r} is a {p['scene']} scene, not {scene}")
    unknown = set(overrides) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"unknown configuration keys {sorted(unknown)}")
    cfg = dict(DEFAULTS)
    cfg.update({k: v for k, v in p.items() if k not in ("scene", "doc")})
    cfg.update({k: v for k, v in overrides.items() if v is not None})
    cfg["scene"], cfg["preset"] = scene, name
    return cfg


def build_rig(cfg: dict, rand: Randomness):
    """The :class:`~turntable_sim.rig.Rig` of a configuration."""
    if cfg["angles_deg"] is not None:
        angles = np.asarray(cfg["angles_deg"], float)
    else:
        angles = uniform_angles_deg(int(cfg["frames"]), float(cfg["step_deg"]), float(cfg["start_deg"]),
                                    float(cfg["jitter_deg"]), rand.rig)
    return make_rig(float(cfg["f_px"]), tuple(cfg["image_size"]), float(cfg["tilt_deg"]),
                    float(cfg["distance"]), angles, c=cfg["c"], pp=cfg["pp"], dist=cfg["dist"],
                    motion=cfg["motion"], dt_per_frame=cfg["dt"])


def missing_frames(cfg: dict, n_frames: int, rand: Randomness) -> tuple:
    """Given missing frames plus, with ``missing_prob``, random ones (never frame 0)."""
    p = float(cfg["missing_prob"])
    if not 0 <= p < 1:
        raise ValueError(f"missing_prob must lie in [0, 1), got {p}")
    given = {int(j) for j in cfg["missing"]}
    bad = [j for j in given if not 0 <= j < n_frames]
    if bad:
        raise ValueError(f"missing frames must lie in [0, {n_frames}), got {sorted(bad)}")
    drawn = {j for j in range(1, n_frames) if rand.frames.uniform() < p}
    return tuple(sorted(given | drawn))


def simulate(scene: str, preset: str | None = None, tracks_only: bool = False,
             progress: bool = False, **overrides) -> Simulation:
    """Run one simulation from a scene name, a preset and configuration overrides.

    Examples
    --------
    >>> sim = simulate("grid", frames=4, seed=1)              # doctest: +SKIP
    >>> sim.truth["centroids_px"][0][24], sim.images[0].shape  # doctest: +SKIP
    """
    cfg = resolve(scene, preset, **overrides)
    return simulate_config(cfg, tracks_only=tracks_only, progress=progress)


def simulate_config(cfg: dict, tracks_only: bool = False, progress: bool = False) -> Simulation:
    """Run a resolved configuration (see :func:`resolve`)."""
    rand = Randomness(int(cfg["seed"]))
    rig = build_rig(cfg, rand)
    render = None if tracks_only else RenderOptions(
        supersample=int(cfg["supersample"]), blur_sigma_px=float(cfg["blur_px"]),
        noise_gray=float(cfg["image_noise"]), gradient=float(cfg["gradient"]))
    track_opts = TrackOptions(noise_px=float(cfg["noise"]), dropout=float(cfg["dropout"]),
                              outliers=float(cfg["outliers"]), visibility=cfg["visibility"],
                              slide_fraction=float(cfg["slide"]))
    missing = missing_frames(cfg, rig.n_frames, rand)
    common = dict(render=render, track_opts=track_opts, rand=rand, missing=missing,
                  occlusion=float(cfg["occlusion"]), progress=progress)
    scene = cfg["scene"]
    if int(cfg["background"]) < 0 or (cfg["background"] and scene != "object"):
        raise ValueError(f"background must be a count >= 0, for object scenes only; got "
                         f"{cfg['background']} for a {scene} scene")
    if scene == "grid":
        grid = GridSpec(int(cfg["rows"]), int(cfg["cols"]), float(cfg["pitch"]),
                        float(cfg["dot_diameter"]), float(cfg["margin"]))
        sim = simulate_grid(rig, grid, **common)
    elif scene == "object":
        shape = Shape(cfg["shape"], float(cfg["size"]), float(cfg["height"]))
        blob_r = float(cfg["blob_radius"])
        if not blob_r > 0:
            raise ValueError(f"blob_radius must be positive, got {blob_r}")
        pts = spread_points(shape, int(cfg["points"]), 2.5 * blob_r, rand.scene)
        sim = simulate_object(rig, shape, pts, blob_r, **common)
        if int(cfg["background"]) > 0:
            sim = add_background(sim, int(cfg["background"]), rand)
    else:
        size = float(cfg["size"])
        if cfg["lines"] == "cube":
            segs = cube_edge_segments(size)
        elif cfg["lines"] == "random":
            segs = random_segments(int(cfg["segments"]), size, 0.2 * size, rand.scene)
        else:
            raise ValueError(f"lines must be 'cube' or 'random', got {cfg['lines']!r}")
        sim = simulate_lines(rig, segs, kind=cfg["lines"], **common)
    sim.truth["preset"] = cfg["preset"]
    sim.truth["seed"] = int(cfg["seed"])
    sim.truth["config"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.items()}
    return sim
