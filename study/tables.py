"""Markdown for the reports: tables, numbers, and a Difference in words (study.statistics).

Formatting only: every number is computed elsewhere, every verdict is study.statistics'.
"""

from __future__ import annotations

from study.statistics import Difference, summarize


def fmt(value, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def interval_words(d: Difference, relative: bool = False, count: bool = True,
                   unit: str = "") -> str:
    """'-0.52 points [-0.90, -0.14] (3 pretraining seeds)', or the relative change in %."""
    if relative and d.relative is not None:
        bounds = d.relative_interval
        shown = f"{d.relative:+.1f} %" + ("" if bounds is None else
                                          f" [{bounds[0]:+.1f}, {bounds[1]:+.1f}]")
    else:
        bounds = d.interval
        shown = f"{d.mean:+.2f}{f' {unit}' if unit else ''}" + (
            "" if bounds is None else f" [{bounds[0]:+.2f}, {bounds[1]:+.2f}]")
    return f"{shown} ({d.counted()})" if count else shown


def change_cell(d: Difference | None) -> str:
    """A table cell: the relative change and its interval, starred when a direction is shown."""
    if d is None or d.relative is None:
        return "-"
    bounds = d.relative_interval
    interval = "" if bounds is None else f" [{bounds[0]:+.1f}, {bounds[1]:+.1f}]"
    return f"{d.relative:+.1f} %{interval}{' *' if d.direction() else ''}"


def spread(values) -> str:
    """'mean +- sd' of a few values: a description, no interval or verdict."""
    summary = summarize(v for v in values if v is not None)
    if summary is None:
        return "-"
    return f"{summary.mean:.2f}" + ("" if summary.sd is None else f" +- {summary.sd:.2f}")
