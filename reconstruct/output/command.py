"""What every command of the project shares: exit codes and the guard that turns any error into one
line on stderr (never a traceback)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: documented exit codes of ``calibrate-camera`` and ``turntable-scan``
EXIT_OK, EXIT_WRITE, EXIT_BAD_INPUT, EXIT_NOT_USABLE = 0, 1, 2, 3


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line on stderr (exit status 2)."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def guarded_main(prog: str, build_parser, run, argv=None) -> int:
    """Parse ``argv`` with ``build_parser()`` and call ``run(args)``, returning an exit code.

    ``ValueError`` (bad input) gives ``EXIT_BAD_INPUT``, ``OSError`` and unexpected exceptions
    ``EXIT_WRITE``, Ctrl-C 130; each prints one line ``prog: ...`` on stderr. Usage errors keep
    argparse's status 2, ``--help`` 0.
    """
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # usage errors (one line, status 2) and --help (status 0)
        return int(e.code or 0)
    try:
        return run(args)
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
