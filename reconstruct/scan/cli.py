"""The ``turntable-scan`` command: structure and motion of an object on a turntable.

Exit status: 0 reconstructed; 2 bad input (options, unreadable or empty input, a track file with
wrong columns or NaN, fewer than three frames, no tracks found, an ``--init`` factorisation given
features it cannot take: ``oliensis`` any missing observation, ``tomasi-kanade`` a frame seeing
fewer than 4 tracks or a track seen in fewer than 2 frames, ``quan-kanade`` fewer than 7 segments
in a frame or a segment in fewer than 3 frames; or the wrong kind of feature); 3 the
reconstruction is not usable (no parallax, the solver failed, a factorisation failed on the data
it took); 1 an output could not be written (or an internal error). Errors are one line on stderr; outputs are written all together or not at all.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from reconstruct.features.images import list_images, read_images
from reconstruct.features.tracking import KltOptions, track_klt, track_monotonicity
from reconstruct.features.background import drop_tracks, still_track_ids
from reconstruct.features.tracks import Tracks, read_segments, read_tracks, write_tracks
from reconstruct.geometry.rig import Camera
from reconstruct.geometry.status import INCOMPLETE
from reconstruct.output.batch import add_batch_options, run_or_batch
from reconstruct.output.command import (EXIT_BAD_INPUT, EXIT_NOT_USABLE, EXIT_OK, OneLineParser, add_common_options,
                                 arg_type, guarded_main, parse_image_size, refuse_inside)
from reconstruct.scan.guess import solve_guessed
from reconstruct.scan.verdict import apply_to_scan, assess_points, assess_segments
from reconstruct.output.export import write_all
from reconstruct.output.ply_lines import ply_line_set
from reconstruct.scan.initialise import METHODS, initial_params, problem_inputs
from reconstruct.scan.inputs import build_model, segment_problem_inputs
from reconstruct.scan.lines import LineResult, LineSfmOptions, LineTruth, reconstruct_segments
from reconstruct.scan.loop import reconstruct_closed
from reconstruct.scan.options import MODES, SfmOptions
from reconstruct.scan.outputs import read_masks, scan_files
from reconstruct.scan.sfm import match_tracks, reconstruct

PROG = "turntable-scan"
TRACKERS = ("klt", "monotonicity")
#: the documented default camera when no calibration is given (see docs/turntable-scan.md)
GUESS_TILT_DEG, GUESS_FOV_DEG = 135.0, 30.0

EPILOG = f"""\
input:
  INPUT is a folder of images (frame k = k-th image in natural name order; tracked with
  --tracker, default monotonicity) or a tracks.csv (header frame,track,u,v[,sigma]; see
  docs/conventions.md). With a tracks.csv and no calibration, --image-size gives the frame size.

start (--init):
  plane          the flat start of section 8 with the incremental scheme and the depth probe
                 (default for turntable motion and for segments alone)
  two-view       essential matrix of frame 0 and its best partner, then each further frame by
                 PnP, incremental; segments triangulated once the views are posed (default for
                 --mode free with point tracks; needs --calibration)
  tomasi-kanade  weak-perspective factorisation of the tracks; oliensis: small-motion perspective
                 factorisation (tracks or segments); quan-kanade: affine line factorisation
                 (--segments only). oliensis needs every feature in every frame; tomasi-kanade
                 takes partial tracks (4 per frame, each in 2 frames), quan-kanade partial
                 segments (7 per frame, each in 3 frames). From such a start all frames are
                 solved in one batch. Features it cannot take, or the wrong kind, exit 2; a
                 factorisation that fails on the data it took exits 3.

line segments (--segments segments.csv, header frame,segment,u1,v1,u2,v2):
  segments, with INPUT (a tracks.csv) optional, reconstructed together (sections 5, 8.3) with
  the camera known: needs --calibration; no --refine-camera, no image folder.
  Outputs scan.json (reconstruct.scan.lines.LineResult.to_json: angles_deg, rms_px, perp_rms_px,
  points, segments [{{segment, xyz1, xyz2}}], history) and points.ply (points and segment
  endpoints with an edge element per segment); --report draws the segments. --init: plane,
  oliensis or quan-kanade (segments alone).

camera:
  --calibration calib.json   the camera is known (calibrate-camera's output); --refine-camera
                             also estimates its pose and focal length. fx != fy and OpenCV's
                             distortion terms are kept (OpenCV's projection); skew is refused.
  --calibration camera.yaml  OpenCV FileStorage intrinsics as they are; the pose is estimated from
                             the default guess below.
  no --calibration           the camera is estimated (pose and focal length; principal point at
                             the image centre) from a default guess: {GUESS_TILT_DEG:g} deg tilt (45 deg
                             above the table), {GUESS_FOV_DEG:g} deg field of view across the larger image
                             side (--guess-tilt, --guess-fov). Turntable mode only. When that
                             scan is not usable, the guess is rolled so the table turns along the
                             tracks' main motion (an axis sideways in the image), both ways.

outputs in --out DIR:
  scan.json        angles_deg per frame id (null without observations), camera (f_px, K,
                   q_cam_table, t_cam_table, tilt_deg), rms_px, median_error_px, iterations,
                   history, stages, rejected counts, points [{{track, xyz}}], err3d with --truth,
                   point_sigma and size, sigma (a standard deviation per angle and camera
                   quantity; 0 where fixed); docs/turntable-scan.md lists every key
  points.ply       the points (trimesh), coloured from the images (median over their frames)
  hull.ply         their convex hull
  cameras.txt, images.txt, points3D.txt   COLMAP text model (world = object frame)
  transforms.json  nerfstudio-style per-frame camera-to-world poses (OpenGL axes), image input
                   only: file_path relative to DIR (--copy-images: copies in DIR/images)
  tracks.csv       the tracker's output (image input only)

example:
  turntable-sim object --preset textured-sphere --out seq
  turntable-scan seq --out scan --calibration calib.json --truth seq/truth.json

exit status: 0 ok, 2 bad input, 3 reconstruction not usable, 1 an output could not be written.
"""


_image_size = arg_type(parse_image_size)


def _angle(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected degrees, got {text!r}")
    if not 0 < v < 180:
        raise argparse.ArgumentTypeError(f"expected degrees in (0, 180), got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog=PROG, description=(
        "Recover the shape of an object on a turntable and the turntable angles (or free per-frame "
        "poses) from images, point tracks or line segments, by Levenberg-Marquardt from a flat "
        "start (Szeliski & Kang 1993) or a factorisation (--init), and export PLY, COLMAP and "
        "nerfstudio files."),
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("input", metavar="INPUT", nargs="?",
                    help="folder of images, or a tracks.csv (optional with --segments)")
    ap.add_argument("--segments", metavar="FILE", help="segments.csv of line segments (see below)")
    ap.add_argument("--init", choices=METHODS, default=None,
                    help="start of the solve (default two-view for --mode free with point tracks, "
                         "else plane; see below)")
    ap.add_argument("--out", required=True, metavar="DIR", help="output folder (created if absent)")
    ap.add_argument("--calibration", metavar="FILE",
                    help="calib.json of calibrate-camera, or an OpenCV FileStorage .yaml/.yml/.xml "
                         "(camera_matrix, distortion_coefficients; its pose is estimated)")
    ap.add_argument("--tracker", choices=TRACKERS, default="monotonicity",
                    help="feature tracker for image input (default monotonicity)")
    ap.add_argument("--mode", choices=MODES, default="turntable",
                    help="turntable: one angle per frame; free: rotation and translation per frame")
    ap.add_argument("--image-size", type=_image_size, metavar="WxH",
                    help="frame size in pixels (tracks.csv input without a calibration)")
    ap.add_argument("--truth", metavar="FILE", help="truth.json of turntable-sim: 3D error per iteration")
    ap.add_argument("--report", metavar="DIR", help="HTML report folder (reconstruct.output.report)")
    ap.add_argument("--refine-camera", action="store_true", help="also estimate the calibrated camera")
    ap.add_argument("--guess-tilt", type=_angle, default=GUESS_TILT_DEG, metavar="DEG",
                    help=f"tilt of the default camera guess (default {GUESS_TILT_DEG:g})")
    ap.add_argument("--guess-fov", type=_angle, default=GUESS_FOV_DEG, metavar="DEG",
                    help=f"field of view of the default camera guess (default {GUESS_FOV_DEG:g})")
    ap.add_argument("--sigma", type=float, default=1.0, metavar="PX",
                    help="observation standard deviation when the tracks carry none (default 1)")
    ap.add_argument("--no-reject", action="store_true", help="no 3-sigma rejection")
    ap.add_argument("--keep-background", action="store_true",
                    help="keep still tracks (by default tracks that do not turn with the table are "
                         "dropped before the solve: reconstruct.features.background)")
    ap.add_argument("--loss", choices=("none", "huber", "cauchy"), default="none",
                    help="robust loss of the point-track solve (default none; docs/reliability.md)")
    ap.add_argument("--copy-images", action="store_true",
                    help="copy the images into DIR/images for transforms.json (default: it names "
                         "them by their path relative to DIR)")
    ap.add_argument("--masks", metavar="DIR",
                    help="silhouettes, one image per input image in the same order (nonzero = "
                         "object); default: segmented from the plain background")
    add_batch_options(ap, "scan")
    add_common_options(ap, "solve stage")
    return ap


# -- inputs -------------------------------------------------------------------------------------------

def read_json(path, what: str) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{what} {path} is not a readable JSON file ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{what} {path} must hold a JSON object")
    return data


def truth_points(truth: dict) -> np.ndarray:
    pts = np.asarray(truth.get("points"), dtype=float) if truth.get("points") is not None else None
    if pts is None or pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError("--truth must hold 'points' as an (n, 3) list (turntable-sim's truth.json)")
    return pts


def truth_for_tracker(tracks: Tracks, truth: dict, true_xyz: np.ndarray) -> np.ndarray:
    """True points indexed by the tracker's track ids (NaN where a track follows no true point),
    matched through the truth's image positions ``centroids_px`` (:func:`match_tracks`)."""
    per_frame = truth.get("centroids_px") or []
    rows = [(f, i, *uv) for f, pts in enumerate(per_frame) for i, uv in enumerate(pts or [])
            if uv is not None]
    out = np.full((int(tracks.track.max()) + 1, 3), np.nan)
    if not rows:
        return out
    a = np.array(rows, dtype=float)
    true_tracks = Tracks(a[:, 0].astype(np.int64), a[:, 1].astype(np.int64), a[:, 2:4])
    for found, true_id in match_tracks(tracks, true_tracks).items():
        if true_id < len(true_xyz):
            out[found] = true_xyz[true_id]
    return out


def check_output_paths(args) -> None:
    """``--out`` and ``--report`` must not be the input folder (the images folder, or the folder
    of the tracks file) nor lie inside it: the command never writes into its input."""
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    if args.input is not None and not (Path(args.input).is_dir() or Path(args.input).is_file()):
        raise ValueError(f"INPUT {args.input} is neither a folder of images nor a tracks file")
    if args.segments is not None and not Path(args.segments).is_file():
        raise ValueError(f"--segments {args.segments} is not a file")
    for given in (args.input, args.segments):
        if given is None:
            continue
        source = Path(given).resolve()
        folder = source if source.is_dir() else source.parent
        for option, value in (("--out", args.out), ("--report", args.report)):
            if value is not None and Path(value).resolve() == source and not source.is_dir():
                raise ValueError(f"{option} {value} is the input")
            refuse_inside(option, value, folder, "images folder" if source.is_dir() else "input folder")


def read_input(args):
    """``(tracks or None, images or None, image names or None)``: a tracks file is read, an images
    folder is listed and read (tracked later, once every other input is checked)."""
    source = Path(args.input)
    if source.is_dir():
        paths = list_images(source)
        return None, read_images(paths, eight_bit=True), [p.name for p in paths]
    if not source.is_file():
        raise ValueError(f"INPUT {source} is neither a folder of images nor a tracks file")
    return read_tracks(source), None, None


def track_images(images, tracker: str, progress: bool, source) -> Tracks:
    if tracker == "klt":
        tracking = track_klt(images, KltOptions(), progress=progress)
    else:
        tracking = track_monotonicity(images, progress=progress)
    if not tracking.usable:
        raise ValueError(f"the {tracker} tracker found no tracks in {source} "
                         f"({tracking.status}: {tracking.message})")
    return tracking.tracks


#: --calibration suffixes read as OpenCV FileStorage (camera_matrix, distortion_coefficients)
OPENCV_SUFFIXES = (".yaml", ".yml", ".xml")


def read_calibration(path) -> Camera:
    """The camera of ``--calibration``: calib.json, or an OpenCV FileStorage file by its suffix."""
    if Path(path).suffix.lower() in OPENCV_SUFFIXES:
        if not Path(path).is_file():
            raise ValueError(f"--calibration {path} is not a file")
        return Camera.from_opencv_yaml(path)
    return Camera.from_calib_json(read_json(path, "--calibration"))


def choose_camera(args, image_size):
    """``(Camera, refine)``: the calibration (calib.json, or an OpenCV YAML whose pose is guessed
    and refined), or the documented default guess to be refined."""
    if args.calibration:
        camera = read_calibration(args.calibration)
        if camera.source == "opencv-yaml":  # intrinsics only: the pose starts from the guess
            guess = Camera.guess(camera.image_size, tilt_deg=args.guess_tilt, fov_deg=args.guess_fov)
            camera = dataclasses.replace(camera, q_cam_table=guess.q_cam_table, t_cam_table=guess.t_cam_table)
        size = camera.image_size or args.image_size or image_size
        if camera.image_size is None and size is not None:
            camera = dataclasses.replace(camera, image_size=size)
        if image_size is not None and camera.image_size != tuple(image_size):
            raise ValueError(f"the images are {image_size[0]}x{image_size[1]} but the calibration is "
                             f"for {camera.image_size[0]}x{camera.image_size[1]}")
        return camera, args.refine_camera or camera.source == "opencv-yaml"
    size = image_size or args.image_size
    if size is None:
        raise ValueError("without --calibration the camera is estimated from a guess that needs the "
                         "frame size: give --image-size WxH")
    if args.mode != "turntable":
        raise ValueError("--mode free needs --calibration (without one only the turntable camera "
                         "is estimated)")
    return Camera.guess(size, tilt_deg=args.guess_tilt, fov_deg=args.guess_fov), True


def _check_in_image(tracks: Tracks, size) -> None:
    if size is None:
        return
    w, h = size
    bad = (tracks.uv[:, 0] < -0.5) | (tracks.uv[:, 0] > w - 0.5) | (tracks.uv[:, 1] < -0.5) | (
        tracks.uv[:, 1] > h - 0.5)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{int(bad.sum())} observations lie outside the {w}x{h} frame (first: frame "
                         f"{tracks.frame[k]}, track {tracks.track[k]} at {tracks.uv[k].tolist()}); "
                         "wrong --image-size or row/column order?")


# -- run ------------------------------------------------------------------------------------------------

def summary(scan: dict) -> str:
    angles = [a for a in scan["angles_deg"] if a is not None]
    line = (f"{PROG}: {scan['n_points']} points over {scan['n_frames']} frames "
            f"({angles[-1] - angles[0]:.1f} deg turned), RMS {scan['rms_px']:.3g} px, median "
            f"{scan['median_error_px']:.3g} px, {scan['rejected']} observations rejected, "
            f"{scan['iterations']} iterations, f {scan['f_px']:.5g} px, tilt {scan['tilt_deg']:.2f} deg")
    if "err3d" in scan:
        line += f", 3D RMS after similarity {scan['err3d']['similarity']:.3g}"
    return line


def check_segment_options(args) -> None:
    """Raise ``ValueError`` for options the segment path (``--segments``) does not take."""
    if args.calibration is None:
        raise ValueError("--segments needs --calibration (line segments are reconstructed with "
                         "the camera known)")
    if args.refine_camera:
        raise ValueError("--segments does not take --refine-camera")
    if args.input is not None and Path(args.input).is_dir():
        raise ValueError("with --segments INPUT must be a tracks.csv, not an images folder")
    if args.init == "tomasi-kanade":
        raise ValueError("--init tomasi-kanade factorises point tracks, not segments: use "
                         "quan-kanade, oliensis or plane with --segments")
    if args.init not in ("plane", "two-view") and args.input is not None:
        raise ValueError(f"--init {args.init} with --segments takes the segments alone (no INPUT "
                         "tracks)")


def not_usable_start(init) -> int:
    """Print why a factorisation start is not usable; exit 2 for features it cannot take
    (``incomplete``), else 3."""
    print(f"{PROG}: error: --init {init.method}: no start ({init.status}): {init.message}",
          file=sys.stderr)
    return EXIT_BAD_INPUT if init.status == INCOMPLETE else EXIT_NOT_USABLE


@dataclass
class Job:
    """One scan as the command read it: the camera, the features an ``--init`` factorises, the
    model a start is made for, and the solve from a start (None: the driver's own, which for points
    closes the loop, reconstruct.scan.loop): ``solve(start) -> (result, loop or None)``."""

    camera: Camera
    features: object                  # Tracks or Segments
    start_model: Callable             # () -> TurntableModel
    solve: Callable                   # (start Params or None) -> (ScanResult or LineResult, loop)
    report_truth: dict | None = None
    image_paths: list | None = None   # the k-th image is frame k (image input)
    copy_images: bool = False
    masks: list | None = None          # silhouettes given with --masks
    extra_files: dict = field(default_factory=dict)
    background_tracks_dropped: int | None = None   # still tracks dropped (points; features.background)


def read_segment_job(args) -> Job:
    """The ``--segments`` scan: segments (and optional point tracks) with the camera known."""
    check_segment_options(args)
    segments = read_segments(args.segments)
    tracks = read_tracks(args.input) if args.input is not None else None
    camera = Camera.from_calib_json(read_json(args.calibration, "--calibration"))
    if camera.intrinsics is not None:
        raise ValueError(f"--segments takes a square-pixel camera with k1, k2 at most; the calibration "
                         f"is {camera.camera_model} (fx != fy or more distortion)")
    truth, report_truth = None, None
    if args.truth:
        truth_json = read_json(args.truth, "--truth")
        try:
            truth = LineTruth.from_sim_truth(truth_json)
        except (KeyError, TypeError, IndexError, ValueError):
            raise ValueError(f"--truth {args.truth} must be turntable-sim's truth.json (points, "
                             "and segments for a lines scene)") from None
        # the report pairs truth points with tracks by id: a lines scene's points are its endpoints
        report_truth = ({k: v for k, v in truth_json.items() if k != "points"}
                        if truth.points is None else truth_json)
    inputs = segment_problem_inputs(segments, tracks, sigma_px=args.sigma)
    options = LineSfmOptions(args.mode, reject_sigma=None if args.no_reject else 3.0,
                             depth_check=args.init == "plane")
    return Job(camera, (tracks, segments) if args.init == "two-view" else segments,
               lambda: build_model(inputs, "turntable" if args.mode == "turntable" else "rigid",
                                   options.projection),
               lambda start: (reconstruct_segments(inputs, camera, dataclasses.replace(
                   options, depth_check=start is None), truth=truth, start=start), None),
               report_truth)


def read_point_job(args) -> Job:
    """The point scan: tracks from a tracks.csv, or tracked in an images folder."""
    if args.init == "quan-kanade":
        raise ValueError("--init quan-kanade factorises line segments: give --segments FILE")
    tracks, images, names = read_input(args)
    image_size = None if images is None else (images[0].shape[1], images[0].shape[0])
    if (args.copy_images or args.masks) and images is None:
        raise ValueError("--copy-images and --masks need a folder of images as INPUT")
    camera, refine = choose_camera(args, image_size)
    masks = read_masks(args.masks, len(names), image_size) if args.masks else None
    truth = read_json(args.truth, "--truth") if args.truth else None
    true_xyz = None if truth is None else truth_points(truth)
    extra = {}
    if images is not None:         # every input is checked: now the (long) tracking
        tracks = track_images(images, args.tracker, not args.quiet, args.input)
        extra["tracks.csv"] = tracks_csv_text(tracks)
    _check_in_image(tracks, camera.image_size)
    still = [] if args.keep_background else still_track_ids(
        tracks, float(np.median(tracks.sigma)) if tracks.sigma is not None else args.sigma)
    tracks = drop_tracks(tracks, still)
    report_truth = truth
    if truth is not None and names is not None:   # tracker ids are not the truth's point ids
        true_xyz = truth_for_tracker(tracks, truth, true_xyz)
        report_truth = {k: v for k, v in truth.items() if k != "points"}
    options = SfmOptions(mode=args.mode, refine_camera=refine, sigma_px=args.sigma,
                         reject_sigma=None if args.no_reject else 3.0, loss=args.loss,
                         progress=not args.quiet,
                         refine_intrinsics=camera.source != "opencv-yaml")
    if args.init_defaulted and camera.intrinsics is not None:
        args.init = "plane"             # the two-view start takes square pixels only
    if args.init != "plane" and camera.intrinsics is not None:
        raise ValueError(f"--init {args.init} starts a square-pixel camera; the calibration is "
                         f"{camera.camera_model}: use --init plane")
    # free motion with the camera refined is solved under P1 in reconstruct.scan.sfm
    projection = "p1" if args.mode == "free" and refine else options.projection

    def solve(start, cam=camera):
        if start is None:          # the plain start closes the loop (reconstruct.scan.loop)
            return reconstruct_closed(tracks, cam, options, truth_points=true_xyz, images=images)
        return reconstruct(tracks, cam, options, truth_points=true_xyz, start=start), None

    return Job(camera, tracks,
               lambda: build_model(problem_inputs(tracks), "turntable" if args.mode == "turntable"
                                   else "rigid", projection),
               solve, report_truth, None if names is None else [Path(args.input) / name for name in names],
               args.copy_images, masks, extra, len(still))


def outputs(result, job: Job, out_dir, loop) -> tuple:
    """``(files, scan, observations, report_extras)`` of a usable result: ``{name: content}`` to
    write (points: :func:`reconstruct.scan.outputs.scan_files`, with colours, surface and loop;
    segments: scan.json and the PLY of points and segments; tracks.csv when the command tracked
    images), the scan.json dict, and what the scan report draws."""
    if isinstance(result, LineResult):
        scan = result.to_json()
        files = {"scan.json": json.dumps(scan, indent=1, allow_nan=False) + "\n",
                 "points.ply": ply_line_set(result.points_xyz(), result.segments_xyz())}
        return (dict(files, **job.extra_files), scan, result.point_observations(),
                dict(segments=result.segments_xyz(), segment_observations=result.segment_observations()))
    products = scan_files(result, out_dir, job.image_paths, copy_images=job.copy_images,
                          masks=job.masks, loop=loop)
    scan = dict(products.scan, background_tracks_dropped=job.background_tracks_dropped)
    products.files["scan.json"] = json.dumps(scan, indent=1, allow_nan=False) + "\n"
    return (dict(products.files, **job.extra_files), scan, result.observations(),
            dict(point_colours=products.colours, surface=products.report_surface()))


def segment_summary(scan: dict) -> str:
    point_rms = "" if scan["point_rms_px"] is None else f", point RMS {scan['point_rms_px']:.3g} px"
    return (f"{PROG}: {len(scan['segments'])} segments and {len(scan['points'])} points over "
            f"{len(scan['frame_ids'])} frames, perpendicular RMS {scan['perp_rms_px']:.3g} px"
            f"{point_rms}, {scan['rejected']} observations rejected, {scan['iterations']} iterations")


def run(args) -> int:
    """The one path of the command: read the inputs, start, solve, refuse or write."""
    out_dir = Path(args.out)
    if args.input is None and args.segments is None:
        raise ValueError("give INPUT (images folder or tracks.csv), --segments FILE, or both")
    check_output_paths(args)
    if not (args.sigma > 0 and np.isfinite(args.sigma)):
        raise ValueError(f"--sigma must be a number > 0, got {args.sigma}")
    args.init_defaulted = args.init is None
    if args.init_defaulted:   # hand-held views need a start from two-view geometry, a turntable the flat one
        args.init = "two-view" if (args.mode == "free" and args.input is not None
                                   and args.calibration is not None) else "plane"
    job = read_segment_job(args) if args.segments is not None else read_point_job(args)
    start = None
    if args.init != "plane":
        init = initial_params(args.init, job.features, job.camera, job.start_model())
        if not init and not args.init_defaulted:
            return not_usable_start(init)
        start = init.params      # None: a defaulted two-view start that failed; the plain start
    rolls = None
    if job.camera.source == "guess":  # the guess whatever the image's roll (reconstruct.scan.guess)
        (result, loop), verdict, rolls = solve_guessed(job.features, job.camera,
                                                       lambda cam: job.solve(start, cam))
    else:
        result, loop = job.solve(start)
        lines = isinstance(result, LineResult)
        flat_free = lines and args.mode == "free" and start is None and args.input is None
        verdict = assess_segments(result, args.sigma, flat_free) if lines else assess_points(result)
    if args.verbose:
        for k, s in enumerate(result.stages):
            print(f"{PROG}: stage {k}: {s['n_frames']} frames, {s['n_points']} points, "
                  f"{s['iterations']} iterations, cost {s['cost']:.6g}, {s['status']}"
                  + (", depth reversed" if s["depth_reversed"] else ""), file=sys.stderr)
    # a refused scan still writes scan.json (usable: false, the reasons, the solution), the tracker's
    # tracks and the report: the solution is kept for inspection; the exports only when usable
    lines = isinstance(result, LineResult)
    if verdict.usable:
        files, scan, observations, report_extras = outputs(result, job, out_dir, loop)
    else:
        files, scan = dict(job.extra_files), result.to_json()
        observations, report_extras = None, {}
        if result.model is not None:       # a solution to inspect
            observations = result.point_observations() if lines else result.observations()
            report_extras = (dict(segments=result.segments_xyz(),
                                  segment_observations=result.segment_observations()) if lines else {})
        if not lines:
            scan["loop"] = None if loop is None else loop.summary()
    scan = apply_to_scan(scan, verdict, result.inputs.frame_ids if lines else result.frame_ids)
    if rolls is not None:
        scan["guess_rolls"] = rolls
    files["scan.json"] = json.dumps(scan, indent=1, allow_nan=False) + "\n"
    if lines and verdict.usable and verdict.unsupported_segments:
        reported = np.array([[x["xyz1"], x["xyz2"]] for x in scan["segments"]]).reshape(-1, 2, 3)
        files["points.ply"] = ply_line_set(result.points_xyz(), reported)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_all(out_dir, files)
    if args.report and result.model is not None:
        from reconstruct.output.report import write_scan_report
        write_scan_report(args.report, {k: v for k, v in scan.items() if v is not None}, observations,
                          camera_centres_in_obj=result.camera_centres_in_obj(), truth=job.report_truth,
                          **report_extras)
    if not verdict.usable:
        print(f"{PROG}: error: reconstruction not usable ({verdict.status}): {verdict.reasons[0]}",
              file=sys.stderr)
        return EXIT_NOT_USABLE
    if not args.quiet:
        print(segment_summary(scan) if lines else summary(scan), file=sys.stderr)
    return EXIT_OK


def tracks_csv_text(tracks: Tracks) -> str:
    """The ``tracks.csv`` text of :func:`reconstruct.features.tracks.write_tracks` (written to a scratch
    folder, so the scan's outputs can be committed together)."""
    with tempfile.TemporaryDirectory() as scratch:
        path = Path(scratch) / "tracks.csv"
        write_tracks(path, tracks)
        return path.read_text()


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    return guarded_main(PROG, build_parser, run_or_batch(PROG, run, argv, "input"), argv)


if __name__ == "__main__":
    sys.exit(main())
