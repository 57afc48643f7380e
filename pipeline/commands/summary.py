"""`lrstereo summary`: evaluation metrics side by side, a screen wide.

    lrstereo summary                                   # the evaluate stage's: pretrained, finetuned
    lrstereo summary A/metrics.json B/metrics.json [--labels a b]

Each file is an evaluate.json (`lrstereo evaluate`, the evaluate stage). The table: D1 (%) and
EPE (px) of all / foreground / background pixels, then the mean depth error (m) per 10 m bin
of true depth, one row per file.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pipeline.errors import UserError

# the evaluate stage's two files, in the order a reader compares them
PIPELINE_METRICS = (("pretrained", Path("results/evaluate/pretrained/metrics.json")),
                    ("finetuned", Path("results/evaluate/metrics.json")))
GROUPS = ("all", "fg", "bg")


class SummaryError(UserError, ValueError):
    """A metrics file that is missing or not an evaluate.json."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("metrics", nargs="*", type=Path,
                        help="evaluate.json files (default: the evaluate stage's pretrained "
                             "and finetuned metrics)")
    parser.add_argument("--labels", nargs="+", help="one row label per file (default: the "
                        "file's folder name)")


def read_metrics(path: Path) -> dict:
    if not path.is_file():
        raise SummaryError(f"{path} not found: make it first (the evaluate stage writes it, "
                           f"or `lrstereo evaluate --out {path}`)")
    try:
        metrics = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise SummaryError(f"{path}: not a JSON file ({error})") from None
    if not isinstance(metrics, dict) or not {"d1", "epe", "depth_epe"} <= set(metrics):
        raise SummaryError(f"{path}: not an evaluate.json (no d1, epe, depth_epe): give a "
                           "file `lrstereo evaluate` wrote")
    return metrics


def cell(value, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def summary_table(rows: list[tuple[str, dict]]) -> str:
    """Two blocks of fixed-width columns: D1 and EPE per pixel group, depth EPE per bin."""
    width = max(12, *(len(label) for label, _ in rows))
    lines = [f"{'':{width}}  " + "  ".join(f"{f'D1 {g}':>7}" for g in GROUPS) + "  "
             + "  ".join(f"{f'EPE {g}':>7}" for g in GROUPS),
             f"{'':{width}}  " + "  ".join(f"{'%':>7}" for _ in GROUPS) + "  "
             + "  ".join(f"{'px':>7}" for _ in GROUPS)]
    for label, m in rows:
        lines.append(f"{label:{width}}  " + "  ".join(f"{cell(m['d1'][g], 2):>7}" for g in GROUPS)
                     + "  " + "  ".join(f"{cell(m['epe'][g], 3):>7}" for g in GROUPS))
    bins = [b for b in rows[0][1]["depth_epe"] if not b.endswith("-inf")]
    lines += ["", f"{'depth EPE (m)':{width}}  " + " ".join(f"{b:>6}" for b in bins)]
    for label, m in rows:
        lines.append(f"{label:{width}}  " + " ".join(f"{cell(m['depth_epe'].get(b), 2):>6}"
                                                   for b in bins))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    paths = list(args.metrics) if args.metrics else [path for _, path in PIPELINE_METRICS]
    if args.labels and len(args.labels) != len(paths):  # before any zip drops a file or a label
        raise SummaryError(f"--labels gives {len(args.labels)} label(s) for {len(paths)} "
                           "file(s): give one per file")
    defaults = [path.parent.name for path in paths] if args.metrics else \
        [label for label, _ in PIPELINE_METRICS]
    files = list(zip(args.labels or defaults, paths, strict=True))
    print(summary_table([(label, read_metrics(path)) for label, path in files]))
    return 0
