"""The demo's one report: a header with the inputs' hashes and the code version, an overview of the
stages (what ran, how long, what was not available), then each stage's own section.

Pure: takes the stages' results (already computed), returns an ``HtmlReport``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from pipelines.report.html import HtmlReport

DONE, FAILED, NOT_AVAILABLE, SKIPPED = "done", "failed", "not available", "skipped"


@dataclass
class StageResult:
    """What one stage of the demo produced.

    Attributes:
        name: the stage as the user knows it ("calib friction", "replay", ...).
        status: ``done``, ``failed`` (with ``message`` the reason), ``not available`` (the library
            is not part of this build), ``skipped`` (an input it needs is missing).
        seconds: wall time [s].
        message: one line for the console and the overview table.
        data: JSON-serialisable payload (goes to ``summary.json``; the report's tables come from it).
        section: the stage's part of the report.
        console: lines to print at the end (Table 2 rows, ESP verdicts).
        highlights: (caption, table) pairs shown at the top of the report, under "Results".
    """

    name: str
    status: str
    seconds: float = 0.0
    message: str = ""
    data: Any = None
    section: HtmlReport | None = None
    console: list[str] = field(default_factory=list)
    highlights: list[tuple[str, pd.DataFrame]] = field(default_factory=list)


def demo_report(title: str, header: dict[str, str], stages: Sequence[StageResult]) -> HtmlReport:
    report = HtmlReport(title, header=header)
    report.add_heading("Stages")
    overview = pd.DataFrame({
        "stage": [s.name for s in stages],
        "status": [s.status for s in stages],
        "time_s": [round(s.seconds, 1) for s in stages],
        "note": [s.message for s in stages],
    })
    report.add_table(overview, caption="What ran", float_format=".1f")
    highlights = [item for stage in stages for item in stage.highlights]
    if highlights:
        report.add_heading("Results")
        for caption, table in highlights:
            report.add_table(table, caption=caption, float_format=".2f", index=False)
    for stage in stages:
        if stage.section is not None:
            report.extend(stage.section, heading_level=2)
        else:
            report.add_heading(stage.name)
            report.add_paragraph(f"{stage.status}: {stage.message}" if stage.message else stage.status)
    return report
