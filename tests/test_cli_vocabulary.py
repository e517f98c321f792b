"""One option vocabulary across the three commands (issue 17, item 1).

* ``reconstruct.output.command`` and ``turntable_sim.cli`` (which may import nothing of reconstruct) hold
  the same three value parsers: lengths with units (a bare number is mm), ``WxH`` sizes and
  ``ROWSxCOLS`` grids; both must read every string alike.
* every command takes ``--version``, ``--quiet`` and ``--verbose``;
* with stdout and stderr not a terminal no line carries a progress bar (on a terminal one is drawn).
"""

from __future__ import annotations

import fcntl
import importlib
import json
import os
import pty
import string
import struct
import subprocess
import sys
import termios
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import reconstruct.output.command as shared
import turntable_sim.cli as sim

ROOT = Path(__file__).resolve().parents[1]
MODULES = {"turntable-sim": "turntable_sim.cli", "calibrate-camera": "calib.cli",
           "turntable-scan": "reconstruct.scan.cli"}
#: what a tqdm bar writes and a plain line never does: carriage returns, the bar's rate and its cursor-up
BAR_MARKS = ("\r", "%|", "it/s", "s/it", "frame/s", "image/s", "\x1b[A")


def _outcome(parse, text):
    try:
        return ("ok", parse(text))
    except ValueError as e:
        return ("error", str(e))


PARSERS = [("parse_length_mm", {}), ("parse_length_mm", {"allow_zero": True}), ("parse_image_size", {}),
           ("parse_grid", {})]
TEXTS = ["19mm", "19", "1.9cm", ".5m", "0.75in", "2.5e1MM", " 19 mm ", "0", "0mm", "-1mm", "19px", "nan",
         "nanmm", "inf", "1e400", "640x480", "640X480", "7×7", "0x480", "1x7", "640 480", "7", "", "x"]


@pytest.mark.parametrize("name, kwargs", PARSERS)
@pytest.mark.parametrize("text", TEXTS)
def test_both_copies_of_the_parsers_agree(name, kwargs, text):
    mine = _outcome(lambda t: getattr(sim, name)(t, **kwargs), text)
    assert mine == _outcome(lambda t: getattr(shared, name)(t, **kwargs), text)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(text=st.text(alphabet=string.digits + ".xXe+- mcinf×", max_size=10))
def test_both_copies_agree_on_any_text(text):
    for name, kwargs in PARSERS:
        assert (_outcome(lambda t: getattr(sim, name)(t, **kwargs), text)
                == _outcome(lambda t: getattr(shared, name)(t, **kwargs), text))


def test_a_bare_number_is_millimetres():
    assert shared.parse_length_mm("19") == shared.parse_length_mm("19mm") == 19.0
    assert shared.parse_length_mm("0.75in") == pytest.approx(19.05, rel=1e-15)  # one rounding


def _run(module, argv, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT), COLUMNS="100")
    return subprocess.run([sys.executable, "-m", module, *map(str, argv)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=300)


@pytest.mark.parametrize("command", MODULES)
def test_every_command_has_the_common_options(command, capsys):
    main = importlib.import_module(MODULES[command]).main
    try:
        code = main(["--version"])
    except SystemExit as e:
        code = e.code
    out = capsys.readouterr().out
    assert code == 0 and out.startswith(command + " ") and out.strip().split()[-1][0].isdigit(), out
    try:
        main(["--help"])
    except SystemExit:
        pass
    text = " ".join(capsys.readouterr().out.split())  # help lines wrap at the terminal width
    for option in ("--version", "--quiet", "--verbose", "never into a log"):
        assert option in text, (command, option)


def _no_bar(text):
    return not any(mark in text for mark in BAR_MARKS)


def test_no_progress_bar_in_a_log(tmp_path):
    """The three commands with stdout and stderr piped (a log): the default output is plain lines."""
    # a small wide-angle rig (test_bad_input.py's): 320x240, grid ~150 px across, calibrates in seconds
    rig = ["--f", "240", "--image-size", "320x240", "--distance", "300mm", "--tilt", "135", "--step", "10",
           "--image-noise", "0.5", "--frames", "4"]
    p = _run("turntable_sim.cli", ["grid", "--out", "g", "--pitch", "19mm", "--grid", "7x7", *rig], tmp_path)
    assert p.returncode == 0 and _no_bar(p.stderr + p.stdout), p.stderr
    p = _run("calib.cli", ["g", "--grid", "7x7", "--pitch", "19", "--out", "calib.json"], tmp_path)
    assert p.returncode == 0 and _no_bar(p.stderr + p.stdout), p.stderr
    assert len(p.stderr.splitlines()) == 1  # the summary line
    assert json.loads((tmp_path / "calib.json").read_text())["image_size"] == [320, 240]
    p = _run("turntable_sim.cli", ["object", "--out", "o", "--tracks-only", "--step", "4", "--noise",
                                   "0.3", "--seed", "3"], tmp_path)
    assert p.returncode == 0 and _no_bar(p.stderr + p.stdout), p.stderr
    p = _run("reconstruct.scan.cli", ["o/tracks.csv", "--out", "scan", "--calibration", "o/truth.json",
                                      "--verbose"], tmp_path)
    assert p.returncode == 0 and _no_bar(p.stderr + p.stdout), p.stderr
    assert all(line.startswith("turntable-scan: ") for line in p.stderr.splitlines()), p.stderr


def test_a_bar_on_a_terminal(tmp_path):
    """The same rendering on a pseudo-terminal (80 columns) draws its bar, so the test above means
    something."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))  # a 0-wide tty draws no bar
    argv = [sys.executable, "-m", "turntable_sim.cli", "grid", "--out", str(tmp_path / "g"), "--frames", "2",
            "--f", "240", "--image-size", "320x240", "--distance", "300", "--tilt", "135"]
    proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, cwd=tmp_path,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert proc.wait(timeout=300) == 0
    text = b"".join(chunks).decode(errors="replace")
    assert "%|" in text and "frame/s" in text, text  # the bar: "grid: 50%|#####  | 1/2 [.., 3.1frame/s]"
