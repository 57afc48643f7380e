"""The paper's ablations (Tables 3-5, the lambda curve) on a recipe whose variants share one
pretraining and differ in finetuning only: docs/RESULTS-<recipe>.md.

plan: the parts and runs; page: the page's words; figures: its lambda curve; sgbm: OpenCV's
StereoSGBM, the one part that is no DVC experiment.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from pipeline.datasets.splits import read_split
from study.ablations import page, plan
from study.ablations.figures import draw_lambda_curve
from study.ablations.sgbm import run_sgbm
from study.face import Study
from study.layout import results_folder
from study.pages import relative, write_page
from study.recipes import recipe_path
from study.runs import params_of, read_study

# studies superseded by another of the same question: recipe -> (by, the commit that has them)
SUPERSEDED = {"benchmark-long": ("benchmark", "a240f19")}


def write(project: Path, recipe: str, out: Path | None = None) -> Path:
    docs = project / "docs"
    out = (out or docs / f"RESULTS-{recipe}.md").resolve()
    folder = results_folder(project, recipe)
    study = read_study(folder)
    if not study:
        raise SystemExit(f"report: no run in {relative(project, folder)}; "
                         f"run `python scripts/studies.py run --recipe {recipe}` first")
    params = params_of(study) or yaml.safe_load((project / "params.yaml").read_text())
    figure = out.parent / "figures" / f"{recipe}_lambda_curve.png"
    draw_lambda_curve(study, figure)
    discussion = docs / f"{recipe}_discussion.md"
    older = SUPERSEDED.get(recipe)
    context = page.Context(
        recipe=recipe, overrides=yaml.safe_load(recipe_path(project, recipe).read_text()) or {},
        params=params,
        train_pairs=len(read_split(project / params["data"]["finetune"]["train_split"])),
        command=f"python scripts/report.py ablations --recipe {recipe}",
        figure=figure.relative_to(out.parent).as_posix(),
        discussion=discussion.relative_to(out.parent).as_posix() if discussion.is_file() else None,
        superseded=None if older is None else (
            f"It supersedes the shorter `{older[0]}` recipe's study of the same ablations (half "
            f"the pretraining), whose page and runs are in git history at commit {older[1]} "
            f"(docs/RESULTS-{older[0]}.md, results/ablation/{older[0]}/)."))
    return write_page(project, out, page.render(context, study))


STUDY = Study(name="ablations", recipe=plan.RECIPE, parts=plan.PARTS, default_parts=plan.PARTS,
              plan=plan.experiments, page=write, before_queue=run_sgbm)
