"""The report page: `report.html` for a `generate` or `campaign` output folder (page.py)."""

from .page import REPORT_NAME, WrittenReport, write_report

__all__ = ["REPORT_NAME", "WrittenReport", "write_report"]
