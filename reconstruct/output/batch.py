"""Batch runs of ``turntable-scan`` and ``calibrate-camera`` on dask.distributed (``--batch``).

A manifest lists the runs: a CSV with the header ``input,calibration,out`` (``calibration`` may be
empty; ``calibrate-camera`` reads ``input,out``), relative paths taken from the manifest's folder,
or a folder of sequence folders (each one a run, written to ``OUT/<name>``). Every run is one task
on a dask.distributed cluster — a ``LocalCluster`` over the machine's cores unless
``--scheduler ADDRESS`` names a running one — and inside the task the command runs in its own
process, so a run that fails (bad input, a result not usable, even a crash) is one failed row and
never stops the others. ``summary.csv`` and ``summary.html`` in ``OUT`` hold every run's verdict
and figures, written together when the last run is done.

dask.distributed is an optional dependency (``pip install 'turntable-sfm[batch]'``); without it
``--batch`` is refused with a message naming the package.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import html
import io
import json
import logging
import os
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from reconstruct.output.command import arg_type, parse_count
from reconstruct.output.export import write_all

#: the module each command runs as (``python -m``), and the file its run writes into ``out``
MODULES = {"turntable-scan": "reconstruct.scan.cli", "calibrate-camera": "calib.cli"}
RESULT_FILES = {"turntable-scan": "scan.json", "calibrate-camera": "calib.json"}
#: the figures of a run's result file in the summary, in this order
FIGURES = {"turntable-scan": ("n_frames", "n_points", "rms_px", "median_error_px", "rejected", "f_px",
                              "tilt_deg", "iterations"),
           "calibrate-camera": ("frames_used", "rms_px", "worst_residual_px", "rejected", "f_px",
                                "tilt_deg", "distance", "iterations")}
#: what each exit status of a command means in the summary
VERDICTS = {0: "done", 1: "could not write", 2: "bad input", 3: "not usable", 130: "interrupted"}
SUMMARY_COLUMNS = ("name", "input", "calibration", "out", "exit", "verdict", "message")


@dataclass(frozen=True)
class Job:
    """One run of a batch: ``input`` (folder or tracks file), optional ``calibration``, ``out``
    folder; ``name`` labels its summary row."""

    name: str
    input: str
    calibration: str | None
    out: str


@dataclass
class Row:
    """The outcome of one run: exit status, its verdict and message (the command's last stderr
    line), and the figures of its result file (``FIGURES``; empty when it wrote none)."""

    job: Job
    exit: int
    verdict: str
    message: str
    figures: dict = field(default_factory=dict)


def read_manifest(path, out_dir, command: str, calibration: str | None = None) -> list[Job]:
    """The runs of a manifest.

    Parameters
    ----------
    path : a CSV file (header ``input,calibration,out`` for turntable-scan, ``input,out`` or the
        same three for calibrate-camera; relative paths are taken from the CSV's folder), or a
        folder whose sub-folders are the sequences, written to ``out_dir/<name>``.
    out_dir : the batch's output folder (the summary; the home of a folder manifest's runs).
    command : ``"turntable-scan"`` or ``"calibrate-camera"``.
    calibration : the calib.json every run of a folder manifest uses (turntable-scan), or None.

    Raises
    ------
    ValueError
        The manifest is missing, has other columns, an empty input or out, two runs writing one
        folder, a run writing into an input, or no runs at all.
    """
    path = Path(path)
    if path.is_dir():
        folders = sorted(p for p in path.iterdir() if p.is_dir() and not p.name.startswith("."))
        jobs = [Job(p.name, str(p), calibration, str(Path(out_dir) / p.name)) for p in folders]
        where = f"--batch folder {path}"
    elif path.is_file():
        if calibration is not None:
            raise ValueError("--calibration goes with a folder manifest; a CSV names one per row "
                             "(column calibration)")
        jobs = _read_csv(path, command)
        where = f"--batch manifest {path}"
    else:
        raise ValueError(f"--batch {path} is neither a manifest CSV nor a folder of sequence folders")
    if not jobs:
        raise ValueError(f"{where} lists no runs")
    outs = [Path(j.out).resolve() for j in jobs]
    if len(set(outs)) < len(outs):
        raise ValueError(f"{where}: two runs write the same out folder")
    inputs = [Path(p).resolve() for j in jobs for p in (j.input, j.calibration) if p]
    for job, out in zip(jobs, outs):
        for source in inputs:
            folder = source if source.is_dir() else source.parent
            if out == folder or folder in out.parents:
                raise ValueError(f"{where}: run {job.name} writes {job.out} into the input {source}")
    return jobs


def _read_csv(path: Path, command: str) -> list[Job]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"--batch manifest {path} cannot be read ({e})") from None
    reader = csv.reader(io.StringIO(text))
    header = [h.strip() for h in next(reader, [])]
    allowed = ([["input", "calibration", "out"]] if command == "turntable-scan"
               else [["input", "out"], ["input", "calibration", "out"]])
    if header not in allowed:
        raise ValueError(f"--batch manifest {path} must have the header "
                         f"{' or '.join(','.join(a) for a in allowed)}, got {','.join(header)!r}")
    base = path.parent
    jobs = []
    for k, fields in enumerate(reader, start=2):
        if not any(f.strip() for f in fields):
            continue  # a blank line
        if len(fields) != len(header):
            raise ValueError(f"--batch manifest {path} line {k}: {len(fields)} fields, the header has "
                             f"{len(header)}")
        row = dict(zip(header, (f.strip() for f in fields)))
        if not row["input"] or not row["out"]:
            raise ValueError(f"--batch manifest {path} line {k}: input and out must not be empty")
        if command == "calibrate-camera" and row.get("calibration"):
            raise ValueError(f"--batch manifest {path} line {k}: calibrate-camera takes no calibration")
        calib = row.get("calibration") or None
        jobs.append(Job(row["out"], str(base / row["input"]),
                        None if calib is None else str(base / calib), str(base / row["out"])))
    return jobs


#: options whose value, in a batch, names a file or folder inside each run's out folder
INSIDE_OUT = ("--report", "--opencv-yaml")


def job_argv(command: str, job: Job, forwarded: list, inside: dict) -> list:
    """The command line of one run: its input, out (and calibration), the batch's other options,
    and each ``inside`` option (``{"--report": "report"}``) naming a path in its out folder."""
    out = job.out if command == "turntable-scan" else str(Path(job.out) / "calib.json")
    argv = [job.input, "--out", out, *forwarded]
    if job.calibration:
        argv += ["--calibration", job.calibration]
    for option, name in inside.items():
        argv += [option, str(Path(job.out) / name)]
    return argv


def run_job(command: str, job: Job, forwarded: list, inside: dict) -> Row:
    """Run one job as ``python -m <command module>`` (a task of the cluster): its exit status, last
    stderr line and the figures of the result file it wrote."""
    if command == "calibrate-camera":
        Path(job.out).mkdir(parents=True, exist_ok=True)  # calibrate-camera writes a file into it
    proc = subprocess.run([sys.executable, "-m", MODULES[command], *job_argv(command, job, forwarded, inside)],
                          capture_output=True, text=True, env=dict(os.environ, COLUMNS="100"))
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    message = lines[-1].removeprefix(f"{command}: ") if lines else ""
    figures = {}
    result = Path(job.out) / RESULT_FILES[command]
    if proc.returncode == 0 and result.is_file():
        data = json.loads(result.read_text())
        figures = {k: data.get(k) for k in FIGURES[command]}
        figures["status"] = data.get("status")
    verdict = VERDICTS.get(proc.returncode, f"failed (exit {proc.returncode})")
    return Row(job, proc.returncode, verdict, message, figures)


@contextlib.contextmanager
def dask_client(scheduler: str | None, n_workers: int | None):
    """A dask.distributed ``Client`` of the scheduler at ``scheduler``, or of a new ``LocalCluster``
    of ``n_workers`` single-threaded worker processes (default: one per core), closed on exit."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ValueError("--batch needs dask.distributed: pip install 'dask[distributed]'") from None
    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except OSError as e:
            raise ValueError(f"--scheduler {scheduler}: no dask scheduler answers there ({e})") from None
        with client:
            yield client
        return
    with LocalCluster(n_workers=n_workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def run_batch(command: str, jobs: list[Job], forwarded: list, inside: dict, client,
              on_done=None) -> list[Row]:
    """Every job as one task of ``client``; ``on_done(row, k, n)`` is called as each finishes.

    A task the cluster loses (its worker died) is a row with verdict ``"task failed"``; the others
    run on. Returns the rows in the order of ``jobs``.
    """
    from dask.distributed import as_completed
    futures = {client.submit(run_job, command, job, forwarded, inside, key=f"{command}-{k}-{job.name}",
                             pure=False, retries=0): k for k, job in enumerate(jobs)}
    rows: list = [None] * len(jobs)
    for done, future in enumerate(as_completed(futures), start=1):
        k = futures[future]
        try:
            rows[k] = future.result()
        except Exception as e:  # the worker died or the task could not run: that run alone failed
            rows[k] = Row(jobs[k], -1, "task failed", f"{type(e).__name__}: {e}")
        if on_done is not None:
            on_done(rows[k], done, len(jobs))
    return rows


def summary_csv(command: str, rows: list[Row]) -> str:
    """``summary.csv``: one line per run, ``SUMMARY_COLUMNS`` then ``status`` and ``FIGURES``."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([*SUMMARY_COLUMNS, "status", *FIGURES[command]])
    for r in rows:
        j = r.job
        writer.writerow([j.name, j.input, j.calibration or "", j.out, r.exit, r.verdict, r.message,
                         r.figures.get("status", ""),
                         *("" if r.figures.get(k) is None else _number(r.figures[k]) for k in FIGURES[command])])
    return buf.getvalue()


def _number(value) -> str:
    return f"{value:.6g}" if isinstance(value, float) else str(value)


def summary_html(command: str, rows: list[Row], report: str | None) -> str:
    """``summary.html``: the table of ``summary.csv``, failed runs marked, each run's out folder (and
    report) linked."""
    esc = html.escape
    n_done = sum(r.exit == 0 for r in rows)
    head = "".join(f"<th>{esc(c)}</th>" for c in ("run", "verdict", "message", "status", *FIGURES[command]))
    body = []
    for r in rows:
        link = Path(r.job.out) / report / "report.html" if report and r.exit == 0 else Path(r.job.out)
        cells = [f'<td><a href="{esc(link.resolve().as_uri())}">{esc(r.job.name)}</a></td>',
                 f'<td class="{"ok" if r.exit == 0 else "bad"}">{esc(r.verdict)}</td>',
                 f"<td>{esc(r.message)}</td>", f"<td>{esc(str(r.figures.get('status', '')))}</td>"]
        cells += [f'<td class="num">{esc("" if r.figures.get(k) is None else _number(r.figures[k]))}</td>'
                  for k in FIGURES[command]]
        body.append("<tr>" + "".join(cells) + "</tr>")
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8"><link rel="icon" href="data:,">',
        f"<title>{esc(command)} batch</title><style>",
        "body { font-family: sans-serif; margin: 1em; color: #222; }",
        "table { border-collapse: collapse; font-size: 0.9em; }",
        "td, th { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; }",
        "th { background: #f0f0f0; } td.num { font-family: monospace; text-align: right; }",
        ".ok { background: #e3f4e3; } .bad { background: #fbe3e3; }", "</style></head><body>",
        f"<h1>{esc(command)} batch: {n_done} of {len(rows)} done</h1>",
        f"<table><tr>{head}</tr>", *body, "</table>",
        '<p>The same table as <a href="summary.csv">summary.csv</a>; each run\'s own output folder '
        "(and report) is linked from its name.</p>", "</body></html>"]) + "\n"


def write_summary(out_dir, command: str, rows: list[Row], report: str | None) -> list[Path]:
    """Write ``summary.csv`` and ``summary.html`` into ``out_dir`` together (atomic)."""
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    return write_all(out_dir, {"summary.csv": summary_csv(command, rows),
                               "summary.html": summary_html(command, rows, report)})


def strip_options(argv: list, options: dict) -> list:
    """``argv`` without the ``options`` (``{option: takes a value}``), in both the ``--opt value``
    and the ``--opt=value`` spelling: what a batch forwards to each of its runs."""
    out, skip = [], False
    for token in argv:
        if skip:
            skip = False
            continue
        name = token.split("=", 1)[0]
        if name in options:
            skip = options[name] and "=" not in token
            continue
        out.append(token)
    return out


# -- the --batch options of a command -------------------------------------------------------------------

def add_batch_options(ap: argparse.ArgumentParser, runs: str) -> None:
    """``--batch MANIFEST``, ``--scheduler ADDRESS`` and ``--workers N`` of a command whose run is
    ``runs`` (e.g. "scan")."""
    g = ap.add_argument_group("batch (dask.distributed)")
    g.add_argument("--batch", metavar="MANIFEST",
                   help=f"run one {runs} per row of a CSV (header input,calibration,out; relative paths "
                        "from its folder) or per sub-folder of a folder (written to OUT/<name>), each "
                        "a task on dask.distributed; --out is the folder of summary.csv and summary.html; "
                        f"--report NAME (and --opencv-yaml NAME) writes each {runs}'s report to "
                        "<its out>/NAME")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="with --batch: the address of a running dask scheduler (default: a LocalCluster "
                        "over this machine's cores)")
    g.add_argument("--workers", type=arg_type(parse_count), metavar="N",
                   help="with --batch: worker processes of the LocalCluster (default: one per core)")


#: the options a batch does not forward to its runs (value taken or not)
BATCH_OWN = {"--batch": True, "--scheduler": True, "--workers": True, "--out": True, "--calibration": True,
             "--report": True, "--opencv-yaml": True, "--quiet": False, "--verbose": False}


def batch_main(command: str, args, argv: list, input_given: bool) -> int:
    """The ``--batch`` path of ``command``: read the manifest, run every job on the cluster, write
    the summary; 0 when every run is done, 3 when any failed (the others are done all the same)."""
    if input_given:
        raise ValueError("--batch takes its inputs from the manifest: give no INPUT")
    if args.out is None:
        raise ValueError("--batch needs --out DIR, the folder of summary.csv and summary.html")
    inside = {opt: getattr(args, opt[2:].replace("-", "_")) for opt in INSIDE_OUT
              if getattr(args, opt[2:].replace("-", "_"), None) is not None}
    for option, name in inside.items():
        if Path(name).name != name:
            raise ValueError(f"with --batch, {option} names a file or folder inside each run's out "
                             f"folder, got {name!r}")
    if args.scheduler and args.workers:
        raise ValueError("--workers sizes the LocalCluster; with --scheduler the cluster's own workers run")
    source = Path(args.batch).resolve()
    out = Path(args.out).resolve()
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {args.out} exists and is not a folder")
    if source.is_dir() and (out == source or source in out.parents):
        raise ValueError(f"--out {args.out} is in the --batch folder {args.batch}: write it elsewhere")
    jobs = read_manifest(args.batch, args.out, command, getattr(args, "calibration", None))
    forwarded = strip_options(argv, BATCH_OWN)

    def said(row: Row, k: int, n: int) -> None:
        if not args.quiet:
            print(f"{command}: [{k}/{n}] {row.job.name}: {row.verdict}"
                  + (f" ({row.message})" if row.message else ""), file=sys.stderr, flush=True)

    with dask_client(args.scheduler, args.workers) as client:
        rows = run_batch(command, jobs, forwarded, inside, client, on_done=said)
    write_summary(args.out, command, rows, inside.get("--report"))
    failed = [r.job.name for r in rows if r.exit != 0]
    if failed:
        print(f"{command}: error: {len(failed)} of {len(rows)} runs failed ({', '.join(failed)}); the "
              f"others are done; see {Path(args.out) / 'summary.csv'}", file=sys.stderr)
        return 3
    if not args.quiet:
        print(f"{command}: {len(rows)} of {len(rows)} runs done; wrote {Path(args.out) / 'summary.csv'} and "
              "summary.html", file=sys.stderr)
    return 0


def run_or_batch(command: str, run, argv: list, input_dest: str):
    """The ``run(args)`` of ``command``, or its ``--batch`` path when ``args.batch`` is given;
    ``input_dest`` is the name of the command's INPUT argument."""
    def go(args) -> int:
        if args.batch is None:
            if args.scheduler or args.workers:
                raise ValueError("--scheduler and --workers go with --batch")
            return run(args)
        return batch_main(command, args, argv, getattr(args, input_dest) is not None)
    return go
