"""The decisive study: does semantic guidance help, or is it reweighting? Every variant
pretrained with its own loss and masks, over pretraining seeds: docs/RESULTS.md.

plan: the parts, runs, chosen lambdas and cost estimate; runs: its runs by seed pair; findings:
the comparisons; answer: the answer's paragraph; page: the page's words; figures: its pictures.
Its state is data in results/ablation/decisive/: STOPPED_FILE says why it stopped before the
end of its plan, STEP_COST_FILE the paper's network's step cost measured against its model's.
"""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from pipeline.machine import machine_description, machine_label
from study.decisive import figures, findings, page, plan
from study.face import Study
from study.layout import results_folder
from study.mask_statistics import mask_source_stats
from study.pages import write_page
from study.recipes import recipe_overrides
from study.runs import params_of, read_study

RECIPE = "decisive"
MASK_STATS = "mask_sources.json"
STOPPED_FILE = "stopped.md"
STEP_COST_FILE = "paper_step_cost.json"
ESTIMATE_FILE = "second_round_estimate.json"


def paper_step_cost(path: Path) -> tuple[float, str] | None:
    """The paper's network's training step over the study model's, and the machine (measured by
    a benchmark that rests in git history, docs/WHAT-WE-TRIED.md); None without the file."""
    if not path.is_file():
        return None
    measured = json.loads(path.read_text())
    return measured["ratio"], machine_label(measured["machine"])


def write(project: Path, recipe: str, out: Path | None = None) -> Path:
    out = (out or project / "docs" / "RESULTS.md").resolve()
    folder = results_folder(project, recipe)
    study = read_study(folder)
    lam, fg_lam = plan.chosen_lambda(folder), plan.fg_lambda(folder)
    retired = fg_lambda_retired(study, fg_lam)
    drawn = {}
    for name, draw in (("bins", lambda p: figures.draw_bins(study, lam, p)),
                       ("lambda", lambda p: figures.draw_lambda(study, p)),
                       ("controls", lambda p: figures.draw_controls(study, lam, p)),
                       ("error_maps", lambda p: figures.draw_error_maps(folder, lam, p))):
        path = out.parent / "figures" / f"decisive_{name}.png"
        if draw(path):
            drawn[name] = path.relative_to(out.parent).as_posix()
    stats, stopped = folder / MASK_STATS, folder / STOPPED_FILE
    planned = [name for name, _ in runs_of(study, folder, plan.PARTS)]
    context = page.Context(
        command="python scripts/report.py decisive", recipe=recipe, params=params_of(study),
        planned=len(planned), lam=lam, fg_lam=fg_lam, fg_retired=retired, figures=drawn,
        mask_stats=json.loads(stats.read_text()) if stats.is_file() else None,
        estimate=plan.recorded_estimate(project, recipe_overrides(project, recipe),
                                        folder / ESTIMATE_FILE),
        paper_step_cost=paper_step_cost(folder / STEP_COST_FILE),
        stopped=stopped.read_text().strip() if stopped.is_file() else None,
        not_run=tuple(name for name in planned if "run" not in study.get(name, {})))
    return write_page(project, out, page.render(context, study))


def fg_lambda_retired(study: dict, fg_lam: float | None) -> str | None:
    """Why the fg-lambda part is retired (None: it is not): its lambda, the lowest mean D1 fg
    on the tuning split, is planned only where the curve identifies it."""
    if fg_lam is None or findings.lambda_identified(study, plan.FG_LABEL, fg_lam):
        return None
    return (f"its lambda, {fg_lam:g}, has the lowest mean {plan.FG_LABEL} on the tuning split, "
            "but the curve does not identify it: not every other lambda is shown higher "
            "(\"Lambda on the tuning split\" gives the intervals), so its runs are not made "
            "until more tuning seeds do")


def runs_of(study: dict, folder: Path, parts):
    """The runs of `parts`: the fg/bg runs once the tuning's lambda is known, the fg-lambda
    part's only where the curve identifies its lambda."""
    fg_lam = plan.fg_lambda(folder)
    return plan.experiments(parts, plan.chosen_lambda(folder),
                            fg_lam=None if fg_lambda_retired(study, fg_lam) else fg_lam)


def planned_runs(parts, seeds, folder: Path):
    """The face's plan: runs_of the folder's finished runs (its finetuning seeds are its own:
    `seeds` is the ablations')."""
    return runs_of(read_study(folder), folder, parts)


def plan_note(folder: Path) -> str | None:
    if plan.chosen_lambda(folder) is None:
        return "(the decisive study's fg/bg runs follow once its tuning has chosen lambda)"
    return None


def estimate(project: Path, recipe: dict, parts, names) -> str:
    return str(plan.estimate(project, recipe, parts, names))


def mask_stats(project: Path, recipe: str) -> Path:
    """What each mask source marks over the finetuning training pairs of the workspace's data,
    and over its pretraining pairs under "pretraining" (`dvc repro` makes data/synth and
    data/masks), for its page."""
    params = yaml.safe_load((project / "params.yaml").read_text())
    masks = project / "data" / "masks"
    stats = mask_source_stats(project, params["data"]["finetune"], masks / "finetune.h5")
    stats["pretraining"] = mask_source_stats(project, params["data"]["pretrain"],
                                             masks / "pretrain.h5")
    stats["machine"] = machine_label(machine_description())
    return write_page(project, results_folder(project, recipe) / MASK_STATS,
                      json.dumps(stats, indent=2) + "\n")


def add_commands(commands, project: Path) -> None:
    """report.py mask-stats [--recipe decisive]."""
    command = commands.add_parser("mask-stats", help="what each mask source marks, into "
                                  f"results/ablation/<recipe>/{MASK_STATS}")
    command.add_argument("--recipe", default=RECIPE)
    command.set_defaults(handler=lambda args: mask_stats(project, args.recipe))


STUDY = Study(name="decisive", recipe=RECIPE, parts=plan.PARTS, default_parts=plan.PARTS,
              plan=planned_runs, page=write, shared_pretraining=False, pictured=plan.pictured,
              estimate=estimate, plan_note=plan_note, add_commands=add_commands)
