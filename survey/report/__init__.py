"""``survey report``: a map checked against a drive with the runtime localizer, as one HTML page.

Public API: ``build_report`` (ceilnav objects in, OUTDIR/report.html and PNGs out),
``ReportOptions``, ``ReportSummary``, ``find_truth``. See docs/survey.md.
"""

from survey.report.build import (REPORT_FILES, ReportOptions, ReportSummary, build_report,
                                 check_report_writable)
from survey.report.relocalization import find_truth

__all__ = ["build_report", "check_report_writable", "ReportOptions", "ReportSummary",
           "REPORT_FILES", "find_truth"]
