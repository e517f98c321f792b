"""The ``calibrate-camera`` command: calibrate a camera from images of a dot grid.

Exit status: 0 calibrated; 2 bad input (options, no or unreadable images, grid found in too few
frames); 3 the calibration is not usable (the solver failed or the problem is degenerate); 1 a file
could not be written (or an internal error). Errors are one line on stderr; no output file is left half written.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from calib.calibrate import DISTORTIONS, MOTIONS, PROJECTIONS, CalibrationOptions, calibrate, observe_images
from calib.io import commit, discard, list_images, read_images, stage_json, stage_opencv_yaml
from calib.printable import write_target
from calib.target import TARGET_KINDS, make_target, parse_dictionary
from reconstruct.geometry.cameras import CAMERA_MODELS
from reconstruct.output.batch import add_batch_options, run_or_batch
from reconstruct.engine.loss import LOSSES
from reconstruct.geometry.status import TOO_FEW_FRAMES
from reconstruct.output.command import (EXIT_BAD_INPUT, EXIT_NOT_USABLE, EXIT_OK, OneLineParser, add_common_options,
                                 arg_type, attach_negative_values, guarded_main, parse_count, parse_grid,
                                 parse_length_mm, refuse_inside)

PROG = "calibrate-camera"

EPILOG = """\
outputs:
  --out FILE          calib.json: projection, K, f_px, s, eta, cx, cy, dist, image_size,
                      R_cam_table, t, c, tilt_deg, distance, angles_deg (null where skipped),
                      rms_px, sigma (a standard deviation per quantity), frames_used, iterations,
                      history, ... (every key: docs/calibrate-camera.md)
  --opencv-yaml FILE  OpenCV FileStorage: camera_matrix, distortion_coefficients, image_width,
                      image_height, avg_reprojection_error
  --report DIR        HTML report (reconstruct.output.report)

examples:
  calibrate-camera --make-target grid.svg --grid 7x7 --pitch 19mm
  turntable-sim grid --out seq --image-noise 0.5
  calibrate-camera seq --grid 7x7 --pitch 19mm --out calib.json --opencv-yaml camera.yaml
  calibrate-camera photos --target chessboard --grid 4x6 --pitch 30mm --motion free --out calib.json

exit status: 0 calibrated, 2 bad input (options, images, grid found in too few frames),
3 calibration not usable, 1 an output could not be written (or an internal error).
"""


_grid, _length = arg_type(parse_grid), arg_type(parse_length_mm)


def _dictionary(text):
    try:
        return parse_dictionary(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e))


def _positive(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}")
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def _names(text):
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"expected parameter names separated by commas, got {text!r}")
    return names


_count = arg_type(parse_count)


#: options whose value carries a unit, so that a negative one ("-1mm") is no number to argparse
LENGTH_OPTIONS = ("--pitch", "--dot-diameter", "--marker-size")


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog=PROG, description=(
        "Calibrate a camera from images of a planar dot grid on a turntable (Szeliski & Kang 1993, "
        "section 7) or held by hand: dot detection, grid labelling and tracking, homography "
        "initialisation, Levenberg-Marquardt with the grid known, 3-sigma rejection, eccentricity-"
        "bias correction and a standard deviation for every estimate. Lengths take a unit (mm, cm, "
        "m, in; e.g. --pitch 19mm); a bare number is mm."),
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("images_dir", metavar="IMAGES_DIR", nargs="?",
                    help="folder of images, in natural name order (not with --make-target or --batch)")
    ap.add_argument("--target", choices=TARGET_KINDS, default="dots",
                    help="dots: the paper's dot grid (default, our detector); circles, "
                         "asymmetric-circles: OpenCV's findCirclesGrid; chessboard: "
                         "findChessboardCornersSB; charuco: OpenCV's CharucoDetector (needs "
                         "--dictionary)")
    ap.add_argument("--grid", type=_grid, required=True, metavar="ROWSxCOLS",
                    help="dots or circles, e.g. 7x7; a chessboard's inner corners (4x6 for 5x7 "
                         "squares); a ChArUco board's squares")
    ap.add_argument("--pitch", type=_length, required=True, metavar="LENGTH",
                    help="dot centre spacing or square side, e.g. 19mm (mm, cm, m, in; a bare number "
                         "is mm; asymmetric circles: the row spacing, half the spacing in a row, as OpenCV)")
    ap.add_argument("--dot-diameter", type=_length, metavar="LENGTH",
                    help="dot diameter, e.g. 9.5mm (default half the pitch); used by the bias correction")
    ap.add_argument("--dictionary", type=_dictionary, metavar="NAME",
                    help="ArUco dictionary of a ChArUco board, e.g. 5X5_100 (OpenCV's DICT_ names)")
    ap.add_argument("--marker-size", type=_length, metavar="LENGTH",
                    help="ArUco marker side of a ChArUco board, e.g. 14mm (default 3/4 of the pitch)")
    ap.add_argument("--out", metavar="FILE", help="calib.json to write (needed with IMAGES_DIR; with --batch: the folder of the "
                         "summary)")
    ap.add_argument("--make-target", metavar="FILE",
                    help="write the target (--target, --grid, --pitch, ...) at true scale to FILE.svg "
                         "(or .pdf, with reportlab), with a ruler and the sizes to check after "
                         "printing, and stop")
    ap.add_argument("--projection", choices=tuple(PROJECTIONS),
                    help="scaled: P2 (s, eta; default), pinhole: P1 (f, t_z)")
    ap.add_argument("--model", type=str.upper, choices=tuple(CAMERA_MODELS), metavar="MODEL",
                    help="a camera model with OpenCV's projection instead of P1/P2, COLMAP's names "
                         "(any case): " + ", ".join(m.lower() for m in CAMERA_MODELS)
                         + "; what the images cannot determine is held and named in calib.json "
                           "'unobservable'")
    ap.add_argument("--fix", type=_names, default=(), metavar="NAMES",
                    help="parameters of --model held at their start values, comma-separated "
                         "(e.g. k3,p1,p2; start: the homographies' f, the image centre, no distortion)")
    ap.add_argument("--motion", choices=tuple(MOTIONS), default="turntable",
                    help="turntable: one angle per frame (default); free: a 6-dof pose per frame")
    ap.add_argument("--estimate-pp", action="store_true",
                    help="estimate the principal point (default: fixed at the image centre)")
    ap.add_argument("--distortion", choices=DISTORTIONS, default="none",
                    help="radial distortion coefficients to estimate (default none)")
    ap.add_argument("--no-bias-correction", action="store_true",
                    help="do not correct the eccentricity bias of the dot centres")
    ap.add_argument("--min-frames", type=_count, default=3, metavar="N",
                    help="fewer frames with the grid found is an error (default 3)")
    ap.add_argument("--dot-radius-px", type=_positive, nargs=2, default=(2.0, 40.0),
                    metavar=("LO", "HI"), help="dot radii to look for, pixels (default 2 40)")
    ap.add_argument("--f-init", type=_positive, metavar="PX",
                    help="start focal length, pixels (default: from the homographies)")
    ap.add_argument("--loss", choices=LOSSES, default="none",
                    help="robust loss of the solves (default none: least squares with the 3-sigma "
                         "rejection only)")
    ap.add_argument("--loss-scale", type=_positive, default=1.0, metavar="PX",
                    help="residual at which the robust loss bends, pixels (default 1)")
    ap.add_argument("--opencv-yaml", metavar="FILE", help="also write an OpenCV FileStorage YAML")
    ap.add_argument("--report", metavar="DIR", help="also write an HTML report folder")
    ap.add_argument("--truth", metavar="FILE",
                    help="a simulator truth.json to compare with in the report")
    add_batch_options(ap, "calibration")
    add_common_options(ap, "frame and solve")
    return ap


def _summary(calib: dict, out: str) -> str:
    sig = calib.get("sigma", {})
    nan = float("nan")
    if calib["projection"] == "opencv":
        focal = (f"{calib['model']}: fx {calib['fx']:.6g} ± {sig.get('fx', nan):.2g}, fy {calib['fy']:.6g} "
                 f"± {sig.get('fy', nan):.2g}, cx {calib['cx']:.5g}, cy {calib['cy']:.5g} px"
                 + (f" ({', '.join(calib['unobservable'])} unobservable: held)" if calib["unobservable"] else ""))
    else:
        focal = f"f {calib['f_px']:.6g} ± {sig.get('f_px', nan):.2g} px"
    cv = calib.get("cross_validation") or {}
    halves = f", halves differ by {cv['ratio']:.2g} sigma" if cv.get("ratio") is not None else ""
    return (f"{PROG}: {focal}{halves}, tilt "
            f"{calib['tilt_deg']:.5g} deg, distance {calib['distance']:.6g}, RMS {calib['rms_px']:.3g} px, "
            f"worst {calib['worst_residual_px']:.3g} px, {calib['rejected']} rejected, "
            f"{calib['frames_used']}/{len(calib['frame_status'])} frames, wrote {out}")


def _check_outputs(args, inputs) -> None:
    outputs = [Path(p).resolve() for p in (args.out, args.opencv_yaml) if p]
    if len(set(outputs)) < len(outputs):
        raise ValueError("--out and --opencv-yaml must name different files")
    taken = {Path(p).resolve() for p in inputs}
    for p in outputs:
        if p in taken:
            raise ValueError(f"output {p} is one of the input files")
        if p.is_dir():
            raise ValueError(f"output {p} is a directory")
    for option, value in (("--out", args.out), ("--opencv-yaml", args.opencv_yaml),
                          ("--report", args.report)):
        refuse_inside(option, value, args.images_dir, "images folder")


def make_target_file(args) -> int:
    """``--make-target``: the target's printable page, nothing else."""
    if args.images_dir is not None or args.out is not None:
        raise ValueError("--make-target takes no IMAGES_DIR and no --out: it only writes the target")
    target = make_target(args.target, args.grid, args.pitch, dot_diameter_mm=args.dot_diameter,
                         marker_mm=args.marker_size, dictionary=args.dictionary)
    paper = write_target(args.make_target, target)
    if not args.quiet:
        print(f"{PROG}: wrote {args.make_target} ({paper}, print at 100 %; the page says what to "
              "measure)", file=sys.stderr)
    return EXIT_OK


def run(args) -> int:
    if args.make_target is not None:
        return make_target_file(args)
    if args.images_dir is None or args.out is None:
        raise ValueError("IMAGES_DIR and --out FILE are needed (or --make-target FILE to print a target, "
                         "or --batch MANIFEST)")
    if args.model and args.projection:
        raise ValueError("--model is OpenCV's pinhole projection: leave out --projection "
                         "(scaled and pinhole are the paper's P2 and P1)")
    options = CalibrationOptions(projection=args.projection or "scaled", motion=args.motion,
                                 camera_model=args.model, fix=args.fix,
                                 estimate_pp=args.estimate_pp, distortion=args.distortion,
                                 correct_bias=not args.no_bias_correction,
                                 min_frames=args.min_frames, f_init_px=args.f_init, loss=args.loss,
                                 loss_scale_px=args.loss_scale)
    options.check()  # before any image is read
    lo, hi = args.dot_radius_px
    if lo > hi:
        raise ValueError(f"--dot-radius-px LO HI: the smallest radius comes first, got {lo:g} {hi:g}")
    target = make_target(args.target, args.grid, args.pitch, dot_diameter_mm=args.dot_diameter,
                         marker_mm=args.marker_size, dictionary=args.dictionary)
    paths = list_images(args.images_dir)
    _check_outputs(args, paths + ([args.truth] if args.truth else []))
    truth = None
    if args.truth:
        try:
            truth = json.loads(Path(args.truth).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"--truth {args.truth} is not a readable JSON file ({e})") from None
    images = read_images(paths)
    progress = None
    if not args.quiet:  # a bar on a terminal only (tqdm's disable=None), never into a log
        from tqdm import tqdm
        progress = lambda items: tqdm(items, desc="grid", unit="image", file=sys.stderr, disable=None,
                                      leave=False)
    obs = observe_images(images, target, radius_range_px=tuple(args.dot_radius_px),
                         image_paths=[str(p) for p in paths], progress=progress,
                         motion=args.motion)
    if args.verbose:
        for p, s in zip(paths, obs.status):
            print(f"{PROG}: {p.name}: {s}", file=sys.stderr)
    result = calibrate(obs, options)
    if result.status == TOO_FEW_FRAMES:
        print(f"{PROG}: error: {result.message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not result.usable:
        print(f"{PROG}: error: calibration not usable ({result.status}): {result.message}",
              file=sys.stderr)
        return EXIT_NOT_USABLE
    calib = result.to_json()
    if args.verbose:
        for entry in calib["bias_passes"]:
            print(f"{PROG}: solve {entry['pass']}: RMS {entry['rms_px']:.4g} px, eccentricity "
                  f"correction max {entry['max_bias_px']:.3g} px (changed by {entry['max_change_px']:.2g}), "
                  f"f {entry['f_px']:.6g}", file=sys.stderr)
    staged = {}
    try:
        staged[args.out] = stage_json(args.out, calib)
        if args.opencv_yaml:
            staged[args.opencv_yaml] = stage_opencv_yaml(args.opencv_yaml, calib)
        if args.report:
            from reconstruct.output.report import write_calibration_report
            first = int(result.frames_used[0])
            write_calibration_report(args.report, calib, result.report_observations(), truth=truth,
                                     frame_image={"path": str(paths[first]), "frame": first})
        commit(staged)
    finally:
        discard(staged)
    for warning in calib["warnings"]:
        print(f"{PROG}: warning: {warning}", file=sys.stderr)
    if not args.quiet:
        print(_summary(calib, args.out), file=sys.stderr)
    return EXIT_OK


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    argv = attach_negative_values([str(a) for a in argv], LENGTH_OPTIONS)
    return guarded_main(PROG, build_parser, run_or_batch(PROG, run, argv, "images_dir"), argv)


if __name__ == "__main__":
    sys.exit(main())
