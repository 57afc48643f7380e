"""Run a study: the paper's ablations or the decisive study, as DVC experiments on a recipe.

    python scripts/studies.py list     [--recipe benchmark-long] [--parts ...] [--seeds 0 1 2] [--only NAME ...]
    python scripts/studies.py estimate [--recipe decisive] [--parts ...]
    python scripts/studies.py run      [--recipe benchmark-long] [--parts ...] [--only NAME ...] [--jobs 1]

Parts of the paper's ablations (docs/RESULTS-<recipe>.md):
  variants  L_disp, L_disp + L_depth, L_disp + lambda fg/bg (lambda 0.6), once per seed
  depth     L_depth alone, first seed
  lambda    L_disp + lambda fg/bg over lambda in 0, 0.2, ..., 1.0, first seed
  sweep     L_disp + lambda fg/bg (lambda 0.6) with other depth ranges and betas, first seed
  sgbm      OpenCV StereoSGBM on the validation images, scored by `lrstereo evaluate`
  precision runtime.precision fp32 and bf16, each seed's whole training (--recipe default)
The decisive study (docs/RESULTS.md; study/decisive.py, --recipe decisive): decisive (every
part), or tuning main controls sparse (its first round), weighted seed2 fg-lambda (its second).

`run` queues the runs not yet exported with DVC's queue and exports each finished one into
results/ablation/<recipe>/<NAME>/ (study.runner): commit that folder. Finished runs are skipped,
so a study can run in parts. To stop: stop the call (Ctrl-C), then `dvc queue stop` (after the
running experiment); while the call runs, it starts DVC's worker again if it stops early.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

from study import decisive
from study.experiments import (
    DEFAULT_PARTS,
    DEFAULT_RECIPE,
    PARTS,
    experiments,
    only,
    results_folder,
)
from study.recipes import RecipeError, recipe_overrides, set_value, with_recipe
from study.runner import StudyError, run_study

PROJECT = Path(__file__).resolve().parents[1]
DECISIVE = "decisive"  # --parts decisive: all of the decisive study's parts


def parse() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=("list", "estimate", "run"))
    parser.add_argument("--recipe", default=DEFAULT_RECIPE, help="recipes/<name>.yaml")
    parser.add_argument("--parts", nargs="+", choices=[*PARTS, DECISIVE, *decisive.PARTS],
                        default=list(DEFAULT_PARTS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2],
                        help="finetuning seeds of the variants part (the first for the others)")
    parser.add_argument("--only", nargs="+", metavar="NAME",
                        help="of the parts' runs, these only (names as `list` prints)")
    parser.add_argument("--jobs", type=int, default=1,
                        help="DVC queue workers (1: runs that share a pretraining train it once)")
    return parser.parse_args()


def main() -> int:
    args = parse()
    try:
        recipe = recipe_overrides(PROJECT, args.recipe)
    except RecipeError as error:
        raise SystemExit(f"study: {error}") from None
    folder = results_folder(PROJECT, args.recipe)
    paper_parts = [part for part in args.parts if part in PARTS]
    decisive_parts = decisive.PARTS if DECISIVE in args.parts else \
        [part for part in args.parts if part in decisive.PARTS]

    def plan() -> list[tuple[str, dict[str, object]]]:
        """The parts' runs; the decisive study's fg/bg runs once their lambda is known."""
        planned = experiments(paper_parts, args.seeds)
        if decisive_parts:
            planned += decisive.experiments(decisive_parts, decisive.chosen_lambda(folder),
                                            fg_lam=decisive.fg_lambda(folder))
        planned = with_recipe(planned, recipe)
        if args.only:
            try:
                planned = only(planned, args.only)
            except ValueError as unknown:
                raise SystemExit(f"study: --only {unknown}: not a run of parts "
                                 f"{' '.join(args.parts)} (see `list`)") from None
        return planned

    if args.command == "estimate":
        print(decisive.estimate(PROJECT, recipe, decisive_parts or decisive.PARTS, args.only))
        return 0
    if args.command == "list":
        for name, overrides in plan():
            print(name, " ".join(f"{k}={set_value(v)}" for k, v in overrides.items()))
        if decisive_parts and decisive.chosen_lambda(folder) is None:
            print("(the decisive study's fg/bg runs follow once its tuning has chosen lambda)")
        return 0
    if "sgbm" in args.parts:
        run_sgbm(folder)
    try:
        done = run_study(PROJECT, args.recipe, plan, jobs=args.jobs,
                         shared_pretraining=not decisive_parts, pictured=decisive.pictured)
    except StudyError as error:
        raise SystemExit(f"study: {error}") from None
    report = "decisive" if decisive_parts else f"ablations --recipe {args.recipe}"
    print(f"study: {done} run(s) exported; commit {folder.relative_to(PROJECT)}, then: "
          f"python scripts/report.py {report}")
    return 0


def run_sgbm(folder: Path) -> None:
    """StereoSGBM on the finetuning set's validation split, through `lrstereo evaluate`."""
    out = folder / "sgbm"
    if (out / "evaluate.json").is_file():
        print("study: sgbm: done before, skipped")
        return
    data = yaml.safe_load((PROJECT / "params.yaml").read_text())["data"]["finetune"]
    split = ["--split", data["val_split"]] if data.get("val_split") else []
    with tempfile.TemporaryDirectory() as predictions:
        for command in (["lrstereo", "sgbm", "--root", data["root"], *split, "--out", predictions],
                        ["lrstereo", "evaluate", "--pred", predictions, "--gt", data["root"],
                         *split, "--out", str(out / "evaluate.json")]):
            if subprocess.run(command, cwd=PROJECT, check=False).returncode != 0:
                raise SystemExit("study: sgbm failed (see above)")


if __name__ == "__main__":
    sys.exit(main())
