"""What every command of the project shares: exit codes, the guard that turns any error into one
line on stderr (never a traceback), and the vocabulary of the options (lengths with units, ``WxH``
sizes, ``RxC`` grids, ``--version``, ``--quiet`` / ``--verbose``).

``turntable_sim`` imports nothing of this package, so its command keeps its own copy of the three
value parsers; tests/test_cli_vocabulary.py checks that both read every string alike.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from importlib import metadata
from pathlib import Path

from numpy.linalg import LinAlgError

#: documented exit codes of ``calibrate-camera`` and ``turntable-scan``
EXIT_OK, EXIT_WRITE, EXIT_BAD_INPUT, EXIT_NOT_USABLE = 0, 1, 2, 3


#: millimetres per length unit; a bare number is millimetres
MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}

_PAIR_RE = re.compile(r"^\s*(\d+)\s*[xX×]\s*(\d+)\s*$")
_LENGTH_RE = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-z]*)\s*$")


def parse_length_mm(text: str, allow_zero: bool = False) -> float:
    """Parse a length into millimetres: a number with a unit (``mm``, ``cm``, ``m``, ``in``), or a
    bare number, which is millimetres.

    ``"19mm"`` -> 19.0, ``"19"`` -> 19.0, ``"0.75in"`` -> 19.05, ``"1.9 cm"`` -> 19.0.

    Raises
    ------
    ValueError
        If the text is no number, the unit is unknown, or the length is not > 0 (>= 0 with
        ``allow_zero``).
    """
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
    """Parse ``"WxH"`` pixels (``"640x480"``) into ``(W, H)``, each >= 1.

    Raises
    ------
    ValueError
        If the text is not two whole numbers joined by ``x``, or either is 0.
    """
    match = _PAIR_RE.match(str(text))
    if not match or int(match.group(1)) < 1 or int(match.group(2)) < 1:
        raise ValueError(f"expected WxH in pixels, e.g. 640x480, got {text!r}")
    return int(match.group(1)), int(match.group(2))


def parse_grid(text: str) -> tuple[int, int]:
    """Parse ``"ROWSxCOLS"`` (``"7x7"``, ``"8x10"``) into ``(rows, cols)``, each >= 2.

    Raises
    ------
    ValueError
        If the text is not two whole numbers joined by ``x``, or either count is below 2.
    """
    match = _PAIR_RE.match(str(text))
    if not match:
        raise ValueError(f"grid must look like ROWSxCOLS, e.g. '7x7', got {text!r}")
    rows, cols = int(match.group(1)), int(match.group(2))
    if rows < 2 or cols < 2:
        raise ValueError(f"grid needs at least 2 rows and 2 columns, got {text!r}")
    return rows, cols


def parse_count(text: str) -> int:
    """A whole number >= 1 (``"4"``); ``ValueError`` otherwise."""
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise ValueError(f"expected a whole number >= 1, got {text!r}")
    return value


def arg_type(parse):
    """``parse`` as an argparse ``type=``: its ``ValueError`` becomes argparse's one-line usage
    error naming the option."""
    def convert(text):
        try:
            return parse(text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e))
    convert.__name__ = parse.__name__
    return convert


def attach_negative_values(argv, options) -> list:
    """``argv`` with ``--pitch -1mm`` written ``--pitch=-1mm`` for each of ``options``: argparse
    takes a separate ``-1mm`` for an unknown option ("expected one argument"); attached, the value
    reaches the value parser and its message ("must be > 0")."""
    out = []
    for token in argv:
        if out and out[-1] in options and len(token) > 1 and token[0] == "-" \
                and (token[1].isdigit() or token[1] == "."):
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def package_version() -> str:
    """The installed version of the ``turntable-sfm`` distribution (setup.cfg)."""
    try:
        return metadata.version("turntable-sfm")
    except metadata.PackageNotFoundError:
        return "(not installed)"


def add_common_options(ap: argparse.ArgumentParser, stages: str = "stage") -> None:
    """``--version``, and ``--quiet`` / ``--verbose`` (one or the other), worded alike on every
    command: progress bars only on a terminal, a summary line, and with ``--verbose`` one plain
    line per ``stages`` (e.g. ``"frame and solve"``)."""
    ap.add_argument("--version", action="version", version=f"%(prog)s {package_version()}",
                    help="print the version and exit")
    talk = ap.add_mutually_exclusive_group()
    talk.add_argument("--quiet", action="store_true",
                      help="print nothing but errors (no progress bars, no summary line)")
    talk.add_argument("--verbose", action="store_true",
                      help=f"also one plain line per {stages} on stderr (progress bars are drawn "
                           "only on a terminal, never into a log)")


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line on stderr (exit status 2)."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def guarded_main(prog: str, build_parser, run, argv=None) -> int:
    """Parse ``argv`` with ``build_parser()`` and call ``run(args)``, returning an exit code.

    ``ValueError`` (bad input) gives ``EXIT_BAD_INPUT``; numpy's ``LinAlgError`` (a singular system
    met while solving: the data do not determine the result) gives ``EXIT_NOT_USABLE``, although it
    is a ``ValueError`` subclass; ``OSError`` and unexpected exceptions ``EXIT_WRITE``, Ctrl-C 130;
    each prints one line ``prog: ...`` on stderr. Usage errors keep argparse's status 2, ``--help`` 0.
    """
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # usage errors (one line, status 2) and --help (status 0)
        return int(e.code or 0)
    try:
        return run(args)
    except LinAlgError as e:
        print(f"{prog}: error: the solve met a singular system ({e}): the data do not determine "
              "the result, it is not usable", file=sys.stderr)
        return EXIT_NOT_USABLE
    except ValueError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return EXIT_WRITE
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a bug: still one line, never a traceback (house rule)
        print(f"{prog}: internal error: {type(e).__name__}: {e}", file=sys.stderr)
        return EXIT_WRITE


def refuse_inside(option: str, value, folder, what: str = "input folder") -> None:
    """Raise ``ValueError`` if the output ``value`` of ``option`` is ``folder`` or lies inside it:
    a command never writes into its input."""
    if value is None:
        return
    folder, target = Path(folder).resolve(), Path(value).resolve()
    if target == folder or folder in target.parents:
        raise ValueError(f"{option} {value} is in the {what} {folder} (input folder); "
                         "write it elsewhere")
