"""The ``turntable-sim`` command: simulate a turntable sequence into a directory."""

from __future__ import annotations

import argparse
import math
import re
import sys
from importlib import metadata

from .output import check_out_dir, prepare_out_dir, write_simulation
from .presets import DEFAULTS, PRESETS, SCENES, resolve, simulate_config

EPILOG = """\
presets (--preset; default grid: szeliski93-calib, object: szeliski93-sphere,
lines: szeliski93-cube-lines); options given on the command line override the preset:
{presets}

output files in DIR:
  frame_000.png ...  8-bit grayscale frames (none for --tracks-only or missing frames)
  tracks.csv         grid and object scenes: header frame,track,u,v; one row per observed
                     point, u = column, v = row in pixels, origin at the centre of the
                     top-left pixel; track = index of the point in truth.json "points"
  segments.csv       lines scenes: header frame,segment,u1,v1,u2,v2; segment s joins points
                     2s and 2s+1 of truth.json "points"
  truth.json         camera K, image_size [W, H], dist [k1,k2,p1,p2,k3], R_cam_table (3x3),
                     q_cam_table (w,x,y,z), t (= t_cam_table), c, tilt_deg, distance = |t|,
                     angles_deg, t_frames, grid, points (object frame), per frame centres_px
                     and centroids_px (null where not seen), outliers [[frame, id], ...], ...
                     (every key: docs/turntable-sim.md). Written last.
  Frames: p_in_table = Rz(theta_j) (p_in_obj - c) + t_j, p_in_cam = R_cam_table p_in_table + t.

example:
  turntable-sim grid --out calib_seq --frames 12 --seed 3
  -> calib_seq/frame_000.png .. frame_011.png, tracks.csv, truth.json
  tracks.csv:
    frame,track,u,v
    0,0,259.466485,267.591472
    0,1,279.477656,267.591472
    ...
exit status: 0 done, 2 bad options or impossible rig, 1 file system error.
"""

SCENE_KEYS = {"grid": {"grid", "pitch", "dot_diameter", "margin"},
              "object": {"shape", "size", "height", "points", "blob_radius", "visibility", "background"},
              "lines": {"lines", "segments", "size", "slide"}}


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line on stderr (exit status 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _finite(text):
    """A finite number (NaN and inf are refused here, before they reach the rig)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}")
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _floats(n):
    def parse(text):
        parts = [p for p in text.replace(",", " ").split() if p]
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {n or 'a list of'} numbers, got {text!r}")
        if not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
        if n and len(vals) != n:
            raise argparse.ArgumentTypeError(f"expected {n} numbers, got {text!r}")
        return tuple(vals)
    return parse


# The option vocabulary of every command of the project (reconstruct.output.command holds the same three
# parsers; this package imports nothing of reconstruct, so it keeps its own copy and
# tests/test_cli_vocabulary.py checks that both read every string alike).

MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}
_PAIR_RE = re.compile(r"^\s*(\d+)\s*[xX×]\s*(\d+)\s*$")
_LENGTH_RE = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-z]*)\s*$")


def parse_length_mm(text: str, allow_zero: bool = False) -> float:
    """A length in millimetres from a number with a unit (mm, cm, m, in) or a bare number (mm);
    ``ValueError`` unless it is > 0 (>= 0 with ``allow_zero``)."""
    match = _LENGTH_RE.match(str(text))
    if not match:
        raise ValueError(f"length must be a number, optionally followed by a unit "
                         f"({', '.join(MM_PER_UNIT)}; a bare number is mm), e.g. '19mm', got {text!r}")
    value, unit = float(match.group(1)), (match.group(2) or "mm").lower()
    if unit not in MM_PER_UNIT:
        raise ValueError(f"unknown length unit {match.group(2)!r} in {text!r}; "
                         f"expected one of {', '.join(MM_PER_UNIT)}")
    if not (math.isfinite(value) and (value >= 0 if allow_zero else value > 0)):
        raise ValueError(f"length must be {'>= 0' if allow_zero else '> 0'}, got {text!r}")
    return value * MM_PER_UNIT[unit]


def parse_image_size(text: str) -> tuple[int, int]:
    """``(W, H)`` pixels from ``"WxH"``; ``ValueError`` unless both are whole numbers >= 1."""
    match = _PAIR_RE.match(str(text))
    if not match or int(match.group(1)) < 1 or int(match.group(2)) < 1:
        raise ValueError(f"expected WxH in pixels, e.g. 640x480, got {text!r}")
    return int(match.group(1)), int(match.group(2))


def parse_grid(text: str) -> tuple[int, int]:
    """``(rows, cols)`` from ``"ROWSxCOLS"``; ``ValueError`` unless both are whole numbers >= 2."""
    match = _PAIR_RE.match(str(text))
    if not match:
        raise ValueError(f"grid must look like ROWSxCOLS, e.g. '7x7', got {text!r}")
    rows, cols = int(match.group(1)), int(match.group(2))
    if rows < 2 or cols < 2:
        raise ValueError(f"grid needs at least 2 rows and 2 columns, got {text!r}")
    return rows, cols


def _arg(parse, **kwargs):
    """``parse`` as an argparse ``type=`` (its ValueError becomes the one-line usage error)."""
    def convert(text):
        try:
            return parse(text, **kwargs)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e))
    return convert


_length, _margin = _arg(parse_length_mm), _arg(parse_length_mm, allow_zero=True)

#: options taking a length, so that a negative one ("-1mm") reaches the parser (see main)
LENGTH_OPTIONS = ("--pitch", "--dot-diameter", "--margin", "--distance", "--size", "--height",
                  "--blob-radius")


def _ints(text):
    try:
        return tuple(int(p) for p in text.replace(",", " ").split() if p)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a list of integers, got {text!r}")


def attach_negative_values(argv) -> list:
    """``argv`` with ``--pitch -1mm`` written ``--pitch=-1mm`` for the length options: argparse
    takes a separate ``-1mm`` for an unknown option; attached, it reaches the length parser."""
    out = []
    for token in argv:
        if out and out[-1] in LENGTH_OPTIONS and len(token) > 1 and token[0] == "-" \
                and (token[1].isdigit() or token[1] == "."):
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def build_parser() -> argparse.ArgumentParser:
    presets = "\n".join(f"  {name:30s} [{p['scene']}] {p['doc']}" for name, p in PRESETS.items())
    ap = OneLineParser(prog="turntable-sim", description=(
        "Simulate a turntable image sequence with ground truth: a dot-grid target (grid), a "
        "textured sphere, cube or can (object), or line segments (lines). Independent pinhole "
        "camera K [R|t] with OpenCV distortion (cv2.projectPoints). Options not given take the "
        "preset's value (presets below), else the default shown. Lengths take a unit (mm, cm, m, "
        "in; e.g. --pitch 19mm); a bare number is mm. Sizes are WxH, grids ROWSxCOLS."),
        epilog=EPILOG.format(presets=presets), formatter_class=argparse.RawDescriptionHelpFormatter)
    D = DEFAULTS
    ap.add_argument("scene", choices=SCENES, help="what to simulate")
    ap.add_argument("--out", required=True, metavar="DIR", help="output directory (created; must be empty)")
    ap.add_argument("--force", action="store_true",
                    help="write into a non-empty DIR, deleting its old frame_*.png, truth.json, "
                         "tracks.csv, segments.csv (nothing else)")
    ap.add_argument("--preset", choices=sorted(PRESETS), metavar="NAME",
                    help="named setup, one of the presets listed below")
    ap.add_argument("--seed", type=int, help=f"random seed (default {D['seed']})")
    ap.add_argument("--tracks-only", action="store_true", help="write truth and tracks, no images")
    try:
        version = metadata.version("turntable-sfm")
    except metadata.PackageNotFoundError:
        version = "(not installed)"
    ap.add_argument("--version", action="version", version=f"%(prog)s {version}",
                    help="print the version and exit")
    talk = ap.add_mutually_exclusive_group()
    talk.add_argument("--quiet", action="store_true",
                      help="print nothing but errors (no progress bars, no summary line)")
    talk.add_argument("--verbose", action="store_true",
                      help="also one plain line per stage on stderr: the resolved rig (camera, tilt, "
                           "distance, angles) before rendering (progress bars are drawn only on a "
                           "terminal, never into a log)")

    g = ap.add_argument_group("sequence and motion")
    g.add_argument("--frames", type=int, metavar="N", help="number of frames")
    g.add_argument("--step", dest="step_deg", type=_finite, metavar="DEG", help="turntable step per frame, degrees")
    g.add_argument("--start", dest="start_deg", type=_finite, metavar="DEG", help="angle of frame 0, degrees (default 0)")
    g.add_argument("--jitter", dest="jitter_deg", type=_finite, metavar="DEG",
                   help="std of Gaussian jitter added to each angle, degrees (default 0)")
    g.add_argument("--angles", dest="angles_deg", type=_floats(0), metavar="LIST",
                   help="explicit angles, degrees, e.g. '0,2,5,9' (overrides --frames/--step/--start/--jitter)")
    g.add_argument("--motion", choices=("turntable", "general", "translation"),
                   help="turntable (t_j = 0), general (angles plus t_j = j*DT) or translation "
                        "(angles 0, t_j = j*DT); default turntable")
    g.add_argument("--dt", type=_floats(3), metavar="'X Y Z'", help="per-frame object translation DT, table frame, mm")

    g = ap.add_argument_group("camera and rig")
    g.add_argument("--f", dest="f_px", type=_finite, metavar="PX", help="focal length, pixels")
    g.add_argument("--image-size", type=_arg(parse_image_size), metavar="WxH",
                   help="image size in pixels (default 640x480)")
    g.add_argument("--pp", type=_finite, nargs=2, metavar=("CX", "CY"),
                   help="principal point, pixels (default ((W-1)/2, (H-1)/2))")
    g.add_argument("--dist", type=_finite, nargs=5, metavar=("K1", "K2", "P1", "P2", "K3"),
                   help="OpenCV distortion coefficients (default 0)")
    g.add_argument("--tilt", dest="tilt_deg", type=_finite, metavar="DEG",
                   help="rotation angle of R_cam_table = Rx(tilt): 90 horizontal, 135 = 45 deg above the table")
    g.add_argument("--distance", type=_length, metavar="LENGTH", help="camera to table origin")
    g.add_argument("--c", type=_floats(3), metavar="'X Y Z'", help="object offset c (object point on the axis), mm")

    g = ap.add_argument_group("images")
    g.add_argument("--supersample", type=int, metavar="S", help=f"S x S samples per pixel (default {D['supersample']})")
    g.add_argument("--blur", dest="blur_px", type=_finite, metavar="PX", help=f"Gaussian blur std, pixels (default {D['blur_px']})")
    g.add_argument("--image-noise", type=_finite, metavar="GRAY", help=f"sensor noise std, gray levels (default {D['image_noise']})")
    g.add_argument("--gradient", type=_finite, metavar="FRAC",
                   help=f"illumination change across the image width (default {D['gradient']})")
    g.add_argument("--occlusion", type=_finite, metavar="P", help="probability per frame of an occluding rectangle (default 0)")
    g.add_argument("--missing", type=_ints, metavar="LIST", help="frames without an image, e.g. '3,7'")
    g.add_argument("--missing-prob", type=_finite, metavar="P", help="probability per frame (not frame 0) of being missing")

    g = ap.add_argument_group("tracks")
    g.add_argument("--noise", type=_finite, metavar="SIGMA", help="track noise std, pixels (default 0)")
    g.add_argument("--dropout", type=_finite, metavar="P", help="probability an observation is dropped (default 0)")
    g.add_argument("--outliers", type=_finite, metavar="FRAC",
                   help="fraction of observations moved 10-50 px (gross outliers; listed in truth.json)")
    g.add_argument("--visibility", choices=("normal", "all"),
                   help="object: a point is seen where its normal faces the camera (normal) or always (all)")
    g.add_argument("--slide", type=_finite, metavar="FRAC", help="lines: endpoint slide along the segment, fraction of its length")

    g = ap.add_argument_group("grid scene")
    g.add_argument("--grid", type=_arg(parse_grid), metavar="ROWSxCOLS",
                   help=f"dots, e.g. 7x7 (default {D['rows']}x{D['cols']})")
    g.add_argument("--pitch", type=_length, metavar="LENGTH", help=f"dot spacing (default {D['pitch']:g}mm)")
    g.add_argument("--dot-diameter", type=_length, metavar="LENGTH",
                   help=f"dot diameter (default {D['dot_diameter']:g}mm)")
    g.add_argument("--margin", type=_margin, metavar="LENGTH",
                   help=f"white border around the outer dot centres (default {D['margin']:g}mm)")

    g = ap.add_argument_group("object scene")
    g.add_argument("--shape", choices=("sphere", "cube", "can"), help="solid (default sphere)")
    g.add_argument("--size", type=_length, metavar="LENGTH",
                   help="sphere diameter, cube side or can diameter; lines: cube side or ball diameter "
                        "(default 100mm)")
    g.add_argument("--height", type=_length, metavar="LENGTH", help=f"can height (default {D['height']:g}mm)")
    g.add_argument("--points", type=int, metavar="N", help="number of surface points / blobs (default 96)")
    g.add_argument("--blob-radius", type=_length, metavar="LENGTH",
                   help=f"blob radius on the surface (default {D['blob_radius']:g}mm)")
    g.add_argument("--background", type=int, metavar="N",
                   help="N still background features that do not turn (tracks only, not drawn; "
                        "ids after the points, listed in truth.json background_tracks; default 0)")

    g = ap.add_argument_group("lines scene")
    g.add_argument("--lines", choices=("cube", "random"), help="cube: 12 edges + 3 face diagonals; random segments")
    g.add_argument("--segments", type=int, metavar="N", help="number of random segments (default 15)")
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(attach_negative_values(argv))
    opts = {k: v for k, v in vars(args).items()
            if (k in DEFAULTS or k == "grid") and v is not None}
    scene_only = set().union(*SCENE_KEYS.values())
    wrong = sorted(k for k in opts if k in scene_only and k not in SCENE_KEYS[args.scene])
    if wrong:
        ap.error(f"--{wrong[0].replace('_', '-')} does not apply to a {args.scene} scene")
    if "grid" in opts:
        opts["rows"], opts["cols"] = opts.pop("grid")
    try:
        cfg = resolve(args.scene, args.preset, **opts)
        check_out_dir(args.out, args.force)
        if args.verbose:
            angles = cfg["angles_deg"]
            span = (f"{len(angles)} frames, {angles[0]:g}..{angles[-1]:g} deg" if angles is not None
                    else f"{cfg['frames']} frames of {cfg['step_deg']:g} deg from {cfg['start_deg']:g}")
            print(f"turntable-sim: {args.scene} scene, preset {cfg['preset']}: f {cfg['f_px']:g} px, "
                  f"image {cfg['image_size'][0]}x{cfg['image_size'][1]}, tilt {cfg['tilt_deg']:g} deg, "
                  f"distance {cfg['distance']:g}, {span}, track noise {cfg['noise']:g} px", file=sys.stderr)
        sim = simulate_config(cfg, tracks_only=args.tracks_only, progress=not args.quiet)
        prepare_out_dir(args.out, args.force)
        written = write_simulation(sim, args.out)
    except ValueError as e:
        print(f"turntable-sim: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"turntable-sim: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("turntable-sim: interrupted", file=sys.stderr)
        return 130
    if not args.quiet:
        n_img = sum(name.endswith(".png") for name in written)
        print(f"turntable-sim: wrote {n_img} frames and {', '.join(w for w in written if not w.endswith('.png'))} "
              f"to {args.out} (preset {cfg['preset']})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
