"""Reports: pure functions from a calibration or scan result to a folder with ``report.html``,
``report.json`` and PNGs (matplotlib Agg plots, PyVista offscreen renders). See docs/reports.md."""

from reconstruct.output.report.calibration import write_calibration_report
from reconstruct.output.report.scan import write_scan_report

__all__ = ["write_calibration_report", "write_scan_report"]
