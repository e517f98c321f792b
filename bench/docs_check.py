"""``make docs-check``: re-run the cheap benches behind docs/ and report every figure that moved.

A table in docs/ that a bench writes is fenced by two comments naming the command::

    <!-- docs-check: bench/scan.py dinosaur --markdown -->
    | quantity | recovered | ... |
    ...
    <!-- /docs-check -->

A fence marked ``(slow)`` (``<!-- docs-check (slow): bench/... -->``) names its command but is
only re-run with ``--slow``. Each command runs once (``python <command>`` from the repository root,
single-threaded BLAS); its markdown table rows are matched to the fenced rows by their label cells
(the leading cells that are not numbers), and every cell whose text differs is reported, except in
columns headed by a time (seconds on a shared machine move on every run) and cells the command
leaves empty (a figure the doc takes from elsewhere). Exit 0 when nothing moved, 1 when a figure
moved or a row is missing, 2 when a command failed.

    python bench/docs_check.py [--slow] [--only SUBSTRING]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FENCE = re.compile(r"<!-- docs-check( \(slow\))?: (.+?) -->\n(.*?)<!-- /docs-check -->", re.S)
NUMBER = re.compile(r"^[-+−]?[\d.]+")


def fenced_tables(docs: Path = ROOT / "docs") -> list[tuple[str, str, bool, list[list[str]]]]:
    """``[(doc name, command, slow, rows)]`` of every fenced table; rows as lists of cells, the
    header and separator rows left out."""
    out = []
    for doc in sorted(docs.glob("*.md")):
        for m in FENCE.finditer(doc.read_text()):
            out.append((doc.name, m.group(2).strip(), bool(m.group(1)), table_rows(m.group(3))))
    return out


def table_rows(text: str) -> list[tuple[list[str], list[str]]]:
    """``[(header cells, row cells)]``: the body rows of the markdown tables in ``text`` (the rows
    after each header's ``| --- |`` line), each with its table's header."""
    rows, header, previous = [], None, None
    for line in text.splitlines():
        line = line.strip()
        if not line.startswith("|"):
            header = previous = None
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        if all(c and set(c) <= set("-: ") for c in cells):
            header = previous
        elif header is not None:
            rows.append((header, cells))
        previous = cells
    return rows


def label(cells: list[str]) -> tuple:
    """The row's key: its leading cells up to the first that starts with a number."""
    key = []
    for c in cells:
        if NUMBER.match(c):
            break
        key.append(c)
    return tuple(key)


def run(command: str) -> str:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, *command.split()], cwd=ROOT, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{command} exited {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}")
    return proc.stdout


def compare(doc_rows, new_rows) -> list[str]:
    """One line per moved figure or missing row of ``doc_rows`` against the re-run's ``new_rows``
    (both from :func:`table_rows`)."""
    by_label = {}
    for header, cells in new_rows:
        by_label.setdefault(label(cells), []).append((header, cells))
    report = []
    for _, cells in doc_rows:
        candidates = by_label.get(label(cells))
        if not candidates:
            report.append(f"row {' | '.join(label(cells)) or cells[0]!r} is not in the output")
            continue
        header, new = candidates.pop(0)
        for i, (old, now) in enumerate(zip(cells, new)):
            timed = i < len(header) and re.search(r"\btime\b|seconds", header[i])
            if old != now and now and not timed:
                report.append(f"row {' | '.join(label(cells))!r}, column {header[i]!r}: {old} -> {now}")
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--slow", action="store_true", help="also the fences marked (slow)")
    ap.add_argument("--only", default="", help="only commands containing this text")
    args = ap.parse_args(argv)
    fences = [f for f in fenced_tables() if (args.slow or not f[2]) and args.only in f[1]]
    outputs, moved, failed = {}, 0, 0
    for doc, command, _, rows in fences:
        if command not in outputs:
            print(f"running {command} ...", flush=True)
            try:
                outputs[command] = table_rows(run(command))
            except RuntimeError as err:
                outputs[command] = err
        new = outputs[command]
        if isinstance(new, RuntimeError):
            print(f"{doc}: {new}")
            failed += 1
            continue
        report = compare(rows, new)
        moved += len(report)
        print(f"{doc} ({command}): " + ("unchanged" if not report else f"{len(report)} moved"))
        for line in report:
            print(f"  {line}")
    skipped = sum(1 for f in fenced_tables() if f[2] and not args.slow)
    print(f"{len(fences)} tables checked, {moved} figures moved, {failed} commands failed"
          + (f"; {skipped} slow tables not re-run (--slow)" if skipped else ""))
    return 2 if failed else (1 if moved else 0)


if __name__ == "__main__":
    sys.exit(main())
