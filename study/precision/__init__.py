"""The precision study: each seed's whole training at fp32 and at bf16, paired by seed, on the
default recipe: docs/PRECISION.md; and the two-run comparison `report.py compare` prints with its
seed spread.

plan: the runs; page: the page's words and the comparison's table.
"""

from __future__ import annotations

import json
from pathlib import Path

from study.face import Study
from study.layout import results_folder
from study.pages import note_of, relative, write_page
from study.precision import page, plan
from study.runs import by_seed, read_study


def write(project: Path, recipe: str, out: Path | None = None) -> Path:
    out = (out or project / "docs" / "PRECISION.md").resolve()
    folder = results_folder(project, recipe)
    study = read_study(folder)
    if not by_seed(study, page.BASELINE) or not by_seed(study, page.CANDIDATE):
        raise SystemExit(f"report: {relative(project, folder)} holds no fp32-seed<N> and "
                         f"bf16-seed<N> runs: run `python scripts/studies.py run --recipe {recipe} "
                         "--parts precision` first")
    return write_page(project, out, page.report(study, "python scripts/report.py precision",
                                                note_of(folder)))


def compare(project: Path, candidate: Path, baseline: Path, folder: Path, out: Path) -> Path:
    """Two single runs of the default recipe (e.g. two recipes), with an interval from this
    study's seed spread: prints the table and writes it as JSON to `out`."""
    spread_runs = by_seed(read_study(folder), page.BASELINE)
    if len(spread_runs) < 2:
        raise SystemExit(f"report: {relative(project, folder)} has {len(spread_runs)} "
                         f"{page.BASELINE}-seed<N> runs; two or more give the spread")
    rows = page.compare_single_runs(json.loads(baseline.read_text()),
                                    json.loads(candidate.read_text()), spread_runs)
    print(page.comparison_table(rows))
    return write_page(project, out, json.dumps(
        {"baseline": relative(project, baseline), "candidate": relative(project, candidate),
         "study": relative(project, folder), "seeds": sorted(spread_runs), "rows": rows},
        indent=2) + "\n")


def add_commands(commands, project: Path) -> None:
    """report.py compare CANDIDATE.json [--baseline ...] [--recipe default] [--out ...]."""
    command = commands.add_parser("compare", help="two single runs, with the precision study's "
                                  "seed spread")
    command.add_argument("candidate", type=Path, help="the candidate run's evaluate metrics.json")
    command.add_argument("--baseline", type=Path,
                         default=project / "results/evaluate/metrics.json")
    command.add_argument("--recipe", default=plan.RECIPE, help="the precision study's recipe")
    command.add_argument("--out", type=Path, default=project / "results/comparison.json")
    command.set_defaults(handler=lambda args: compare(
        project, args.candidate, args.baseline, results_folder(project, args.recipe), args.out))


STUDY = Study(name="precision", recipe=plan.RECIPE, parts=plan.PARTS, default_parts=plan.PARTS,
              plan=plan.experiments, page=write, add_commands=add_commands)
