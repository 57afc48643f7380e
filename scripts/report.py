"""The one report command: every results page, from the studies' exported metrics.

    python scripts/report.py ablations [--recipe benchmark-long]   # docs/RESULTS-<recipe>.md
    python scripts/report.py decisive                               # docs/RESULTS.md
    python scripts/report.py precision                              # docs/PRECISION.md
    python scripts/report.py all                                    # the three pages
    python scripts/report.py mask-stats                             # what each mask source marks
    python scripts/report.py compare CANDIDATE.json [--baseline results/evaluate/metrics.json]

Each reads results/ablation/<recipe>/ as `python scripts/studies.py run` exports it. The
numbers, intervals and verdicts are study.statistics' and the pages' words are the study
package's (study.ablations_report, study.decisive_report, study.precision_report); this command
reads the files around them, draws the figures into docs/figures/ and writes the pages. A page
may be made at any point of its study: it says how many runs have finished.
`compare`: two single runs of the default recipe (e.g. two recipes), with an interval from the
precision study's seed spread; writes a JSON beside printing the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

from pipeline.datasets.splits import read_split
from pipeline.machine import machine_description, machine_label
from study import ablations_report, decisive, decisive_report, figures, precision_report
from study.experiments import DEFAULT_RECIPE, results_folder
from study.mask_statistics import mask_source_stats
from study.recipes import RecipeError, recipe_overrides, recipe_path
from study.runs import by_seed, params_of, read_study

PROJECT = Path(__file__).resolve().parents[1]
DOCS = PROJECT / "docs"
DECISIVE_RECIPE = "decisive"
PRECISION_STUDY = results_folder(PROJECT, "default")
MASK_STATS = "mask_sources.json"
NOTE_FILE = "note.md"  # in a study folder: a paragraph its page adds at the end
# studies superseded by another of the same question: recipe -> (by, the commit that has them)
SUPERSEDED = {"benchmark-long": ("benchmark", "a240f19")}


def relative(path: Path) -> str:
    path = path.resolve()
    return path.relative_to(PROJECT).as_posix() if path.is_relative_to(PROJECT) else str(path)


def write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    print(f"wrote {relative(path)}")


def ablations(recipe: str, out: Path | None = None) -> Path:
    out = (out or DOCS / f"RESULTS-{recipe}.md").resolve()
    study = read_study(results_folder(PROJECT, recipe))
    if not study:
        raise SystemExit(f"report: no run in {relative(results_folder(PROJECT, recipe))}; "
                         f"run `python scripts/studies.py run --recipe {recipe}` first")
    params = params_of(study) or yaml.safe_load((PROJECT / "params.yaml").read_text())
    figure = out.parent / "figures" / f"{recipe}_lambda_curve.png"
    figures.draw_ablations_lambda_curve(study, figure)
    discussion = DOCS / f"{recipe}_discussion.md"
    older = SUPERSEDED.get(recipe)
    context = ablations_report.Context(
        recipe=recipe, overrides=yaml.safe_load(recipe_path(PROJECT, recipe).read_text()) or {},
        params=params,
        train_pairs=len(read_split(PROJECT / params["data"]["finetune"]["train_split"])),
        command=f"python scripts/report.py ablations --recipe {recipe}",
        figure=figure.relative_to(out.parent).as_posix(),
        discussion=discussion.relative_to(out.parent).as_posix() if discussion.is_file() else None,
        superseded=None if older is None else (
            f"It supersedes the shorter `{older[0]}` recipe's study of the same ablations (half "
            f"the pretraining), whose page and runs are in git history at commit {older[1]} "
            f"(docs/RESULTS-{older[0]}.md, results/ablation/{older[0]}/)."))
    write(out, ablations_report.render(context, study))
    return out


def decisive_page(out: Path | None = None) -> Path:
    out = (out or DOCS / "RESULTS.md").resolve()
    folder = results_folder(PROJECT, DECISIVE_RECIPE)
    study = read_study(folder)
    lam, fg_lam = decisive.chosen_lambda(folder), decisive.fg_lambda(folder)
    drawn = {}
    figure_dir = out.parent / "figures"
    for name, draw in (("bins", lambda p: figures.draw_bins(study, lam, p)),
                       ("lambda", lambda p: figures.draw_lambda(study, p)),
                       ("controls", lambda p: figures.draw_controls(study, lam, p)),
                       ("error_maps", lambda p: figures.draw_error_maps(
                           folder, decisive_report.pictured_variants(lam), p))):
        path = figure_dir / f"decisive_{name}.png"
        if draw(path):
            drawn[name] = path.relative_to(out.parent).as_posix()
    stats = folder / MASK_STATS
    recipe = recipe_overrides(PROJECT, DECISIVE_RECIPE)
    planned = [name for name, _ in decisive.experiments(decisive.PARTS, lam, fg_lam=fg_lam)]
    context = decisive_report.Context(
        command="python scripts/report.py decisive", recipe=DECISIVE_RECIPE,
        params=params_of(study),
        planned=len(planned), lam=lam,
        fg_lam=fg_lam, figures=drawn,
        mask_stats=json.loads(stats.read_text()) if stats.is_file() else None,
        estimate=decisive.recorded_estimate(PROJECT, recipe, folder / "second_round_estimate.json"),
        paper_step_cost=paper_step_cost(PROJECT / "bench" / "results" / "study_model.json"),
        stopped=decisive.STOPPED,
        not_run=tuple(name for name in planned if "run" not in study.get(name, {})))
    write(out, decisive_report.render(context, study))
    return out


def paper_step_cost(path: Path) -> tuple[float, str] | None:
    """The paper's network's training step over the study model's, measured by the former
    bench_study_model.py (docs/WHAT-WE-TRIED.md), and the machine; None without the file."""
    if not path.is_file():
        return None
    measured = json.loads(path.read_text())
    return measured["ratio"], machine_label(measured["machine"])


def precision(study_folder: Path = PRECISION_STUDY, out: Path | None = None) -> Path:
    out = (out or DOCS / "PRECISION.md").resolve()
    study = read_study(study_folder)
    if not by_seed(study, precision_report.BASELINE) or not by_seed(study, precision_report.CANDIDATE):
        raise SystemExit(f"report: {relative(study_folder)} holds no fp32-seed<N> and "
                         "bf16-seed<N> runs: run `python scripts/studies.py run --recipe default "
                         "--parts precision` first")
    note = study_folder / NOTE_FILE
    write(out, precision_report.report(study, "python scripts/report.py precision",
                                       note.read_text().strip() if note.is_file() else ""))
    return out


def mask_stats(recipe: str = DECISIVE_RECIPE) -> Path:
    """What each mask source marks over the finetuning training pairs of the workspace's data
    (`dvc repro` makes data/synth/kitti and data/masks/finetune.h5)."""
    params = yaml.safe_load((PROJECT / "params.yaml").read_text())
    stats = mask_source_stats(PROJECT, params["data"]["finetune"],
                              PROJECT / "data" / "masks" / "finetune.h5")
    stats["machine"] = machine_label(machine_description())
    out = results_folder(PROJECT, recipe) / MASK_STATS
    write(out, json.dumps(stats, indent=2) + "\n")
    return out


def compare(candidate: Path, baseline: Path, study_folder: Path, out: Path) -> Path:
    spread_runs = by_seed(read_study(study_folder), precision_report.BASELINE)
    if len(spread_runs) < 2:
        raise SystemExit(f"report: {relative(study_folder)} has {len(spread_runs)} "
                         f"{precision_report.BASELINE}-seed<N> runs; two or more give the spread")
    rows = precision_report.compare_single_runs(json.loads(baseline.read_text()),
                                                json.loads(candidate.read_text()), spread_runs)
    print(precision_report.comparison_table(rows))
    write(out, json.dumps({"baseline": relative(baseline), "candidate": relative(candidate),
                           "study": relative(study_folder), "seeds": sorted(spread_runs),
                           "rows": rows}, indent=2) + "\n")
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    pages = parser.add_subparsers(dest="page", required=True)
    page = pages.add_parser("ablations", help="docs/RESULTS-<recipe>.md")
    page.add_argument("--recipe", default=DEFAULT_RECIPE)
    page.add_argument("--out", type=Path)
    page = pages.add_parser("decisive", help="docs/RESULTS.md")
    page.add_argument("--out", type=Path)
    page = pages.add_parser("precision", help="docs/PRECISION.md")
    page.add_argument("--study", type=Path, default=PRECISION_STUDY)
    page.add_argument("--out", type=Path)
    pages.add_parser("all", help="the three pages")
    page = pages.add_parser("mask-stats", help="results/ablation/<recipe>/mask_sources.json")
    page.add_argument("--recipe", default=DECISIVE_RECIPE)
    page = pages.add_parser("compare", help="two single runs, with the precision study's spread")
    page.add_argument("candidate", type=Path, help="the candidate run's evaluate metrics.json")
    page.add_argument("--baseline", type=Path, default=PROJECT / "results/evaluate/metrics.json")
    page.add_argument("--study", type=Path, default=PRECISION_STUDY)
    page.add_argument("--out", type=Path, default=PROJECT / "results/comparison.json")
    args = parser.parse_args()
    try:
        if args.page in ("ablations", "all"):
            ablations(getattr(args, "recipe", DEFAULT_RECIPE), getattr(args, "out", None))
        if args.page in ("decisive", "all"):
            decisive_page(getattr(args, "out", None))
        if args.page in ("precision", "all"):
            precision(getattr(args, "study", PRECISION_STUDY), getattr(args, "out", None))
        if args.page == "mask-stats":
            mask_stats(args.recipe)
        if args.page == "compare":
            compare(args.candidate, args.baseline, args.study, args.out)
    except RecipeError as error:
        raise SystemExit(f"report: {error}") from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
