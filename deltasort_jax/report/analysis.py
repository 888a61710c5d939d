"""The report sections of the analysis studies, in the order REPORT.md shows them.

Each renders from the files its study wrote (``report_md(out_dir) -> str``).
"""

from __future__ import annotations

from ..studies import bounds, calibration, lambda_search
from . import figures

SECTIONS = {
    "lambda_search": lambda_search.report_md,
    "bounds": bounds.report_md,
    "calibration": calibration.report_md,
    "figures": figures.report_md,
}
