"""The report sections of the analysis studies, in the order REPORT.md shows them.

Each renders from the files its study wrote (``report_md(out_dir) -> str``; a study
that has not run gets a note naming its command, :func:`deltasort_jax.report.sections.section_md`).
The keys are the studies' step names (:data:`deltasort_jax.studies.reproduce.STUDY_NAMES`).
"""

from __future__ import annotations

from . import bounds, calibration, figures, han_continuous, lambda_search, line, planners_continuous, vision
from . import planners as lookahead_planners

SECTIONS = {
    "lambda_search": lambda_search.report_md,
    "bounds": bounds.report_md,
    "calibration": calibration.report_md,
    "figures": figures.report_md,
    "vision": vision.report_md,
    "han_oneshot": lookahead_planners.oneshot_md,
    "han_continuous": han_continuous.report_md,
    "planners_paper": lookahead_planners.paper_md,
    "planners_continuous": planners_continuous.report_md,
    "planners_decision": lookahead_planners.decision_md,
    "line": line.report_md,
}
