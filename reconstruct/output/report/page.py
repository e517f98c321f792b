"""``report.html`` and ``report.json`` from a report description, written atomically into a folder.

A report description is a plain dict::

    {"generator": GENERATOR, "kind": "calibration" | "scan", "title": str,
     "status": str | None, "message": str | None, "usable": bool | None, "notes": [str],
     "table": [{"name", "unit", "value", "sigma", "truth"}],
     "tables": [{"id", "title", "caption", "columns": [str], "rows": [[value, ...]]}],  (optional)
     "figures": [{"id", "file", "title", "caption", "data"}
                 or {"id", "title", "caption", "items": [{"file", "caption", "data"}]}]}

A figure with ``items`` is a gallery of thumbnails, each linked to its own PNG.

``report.json`` is that dict (NaN written as null); ``report.html`` shows the same table and the PNG
of every figure by a relative link, so the folder can be moved or served as it is.
"""

from __future__ import annotations

import html
import json
import os
import shutil
import tempfile
from pathlib import Path

from reconstruct.output.report.contract import finite_or_none
from reconstruct.output.report.table import format_cell

GENERATOR = "turntable-sfm report"

_CSS = """
body { font-family: sans-serif; max-width: 1100px; margin: 1em auto; padding: 0 1em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; font-size: 0.9em; }
td, th { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
th { background: #f0f0f0; } td.num { font-family: monospace; }
.status { padding: 0.4em 0.8em; border-radius: 4px; display: inline-block; }
.ok { background: #e3f4e3; } .bad { background: #fbe3e3; }
.note { background: #fff6d8; padding: 0.4em 0.8em; margin: 0.3em 0; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #444; }
.gallery { display: flex; flex-wrap: wrap; gap: 0.5em; }
.gallery figure { margin: 0; width: 260px; } .gallery figcaption { font-size: 0.8em; }
"""

#: statuses shown as a success when the result has no ``usable`` flag (the engine's ``USABLE`` and
#: the scan's ``"ok"``).
OK_STATUSES = ("converged", "max_iterations", "ok")


def render_html(report: dict) -> str:
    """The HTML page of a report description (no scripts; images, and a figure that is an HTML
    page such as the scan's 3D view, by relative links)."""
    esc = html.escape
    status = report.get("status")
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             '<link rel="icon" href="data:,">',
             f"<title>{esc(report['title'])}</title><style>{_CSS}</style></head><body>",
             f"<h1>{esc(report['title'])}</h1>"]
    if status is not None:
        usable = report.get("usable")
        cls = "ok" if (usable if isinstance(usable, bool) else status in OK_STATUSES) else "bad"
        message = report.get("message") or ""
        parts.append(f'<p class="status {cls}">status: <b>{esc(str(status))}</b>'
                     f"{' — ' + esc(str(message)) if message else ''}</p>")
    for note in report.get("notes", []):
        parts.append(f'<p class="note">{esc(note)}</p>')
    rows = report.get("table", [])
    if rows:
        has_truth = any(r.get("truth") is not None for r in rows)
        parts.append("<h2>Parameters</h2><table><tr><th>parameter</th><th>unit</th>"
                     "<th>value ± standard deviation</th>" + ("<th>truth</th>" if has_truth else "")
                     + "</tr>")
        for r in rows:
            truth_cell = (f'<td class="num">{esc(format_cell(r["truth"]))}</td>'
                          if has_truth and r.get("truth") is not None else
                          "<td></td>" if has_truth else "")
            parts.append(f"<tr><td>{esc(r['name'])}</td><td>{esc(r['unit'])}</td>"
                         f'<td class="num">{esc(format_cell(r["value"], r.get("sigma")))}</td>'
                         f"{truth_cell}</tr>")
        parts.append("</table>")
    for t in report.get("tables", []):
        parts.append(f'<h2 id="{esc(t["id"])}">{esc(t["title"])}</h2>'
                     f"<p>{esc(t.get('caption', ''))}</p><table><tr>"
                     + "".join(f"<th>{esc(c)}</th>" for c in t["columns"]) + "</tr>")
        for row in t["rows"]:
            parts.append("<tr>" + "".join(f'<td class="num">{esc(format_cell(v))}</td>' if not isinstance(v, str)
                                          else f"<td>{esc(v)}</td>" for v in row) + "</tr>")
        parts.append("</table>")
    for fig in report.get("figures", []):
        if "items" in fig:
            parts.append(f'<h2 id="{esc(fig["id"])}">{esc(fig["title"])}</h2>'
                         f"<p>{esc(fig['caption'])}</p><div class=\"gallery\">")
            parts.extend(f'<figure><a href="{esc(item["file"])}"><img src="{esc(item["file"])}" '
                         f'alt="{esc(item["caption"])}"></a><figcaption>{esc(item["caption"])}</figcaption>'
                         "</figure>" for item in fig["items"])
            parts.append("</div>")
            continue
        shown = (f'<iframe src="{esc(fig["file"])}" title="{esc(fig["title"])}" '
                 'style="width:100%;height:660px;border:1px solid #eee"></iframe>'
                 if fig["file"].endswith(".html") else
                 f'<img src="{esc(fig["file"])}" alt="{esc(fig["title"])}">')
        parts.append(f'<h2 id="{esc(fig["id"])}">{esc(fig["title"])}</h2><figure>{shown}'
                     f"<figcaption>{esc(fig['caption'])}</figcaption></figure>")
    parts.append(f'<p style="color:#888;font-size:0.8em">written by {esc(GENERATOR)}; the numbers '
                 "behind every figure are in <a href=\"report.json\">report.json</a>.</p>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def is_report_dir(path: Path) -> bool:
    """True when ``path`` is a folder holding a report this module wrote."""
    try:
        with open(path / "report.json", encoding="utf-8") as f:
            return json.load(f).get("generator") == GENERATOR
    except (OSError, ValueError, AttributeError):
        return False


def check_out_dir(out_dir, inputs=()) -> Path:
    """Check that ``out_dir`` may be (re)written: absent, empty, or a previous report, and not holding
    any of the ``inputs`` paths. Returns it as an absolute Path."""
    out = Path(out_dir).absolute()
    real_out = out.resolve()  # compare through symbolic links
    for p in inputs:
        real_p = Path(p).resolve()
        if real_out == real_p or real_out in real_p.parents:
            raise ValueError(f"report folder {str(out)!r} would replace the input {str(p)!r}")
    if out.exists():
        if not out.is_dir():
            raise ValueError(f"report folder {str(out)!r} exists and is not a folder")
        if any(out.iterdir()) and not is_report_dir(out):
            raise ValueError(f"report folder {str(out)!r} exists and does not hold a report; "
                             "choose a new or empty folder")
    return out


def write_report_dir(out_dir, report: dict, build, inputs=()) -> Path:
    """Write a report folder atomically.

    ``build(tmp_dir)`` writes the PNGs into a fresh temporary folder beside ``out_dir`` and returns
    the figure entries; then ``report.json`` and ``report.html`` are added and the folder is renamed
    into place, replacing a previous report. If anything fails the temporary folder is removed and
    ``out_dir`` is left as it was.

    Returns
    -------
    Path of ``report.html``.
    """
    out = check_out_dir(out_dir, inputs)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        report = dict(report, figures=build(tmp))
        report = finite_or_none(report)
        with open(tmp / "report.json", "w", encoding="utf-8") as f:
            json.dump(report, f, indent=1, allow_nan=False)
        (tmp / "report.html").write_text(render_html(report), encoding="utf-8")
        os.chmod(tmp, 0o755)  # mkdtemp makes it private; a report is meant to be read
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.rename(out, old / "report")
            try:
                os.rename(tmp, out)
            except OSError:
                os.rename(old / "report", out)  # put the previous report back
                raise
            shutil.rmtree(old)
        else:
            os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out / "report.html"
