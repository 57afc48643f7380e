"""Run a study as DVC experiments on a recipe: every study of study.registry, none named here.

    python scripts/studies.py list     [--recipe benchmark-long] [--parts ...] [--seeds 0 1 2] [--only NAME ...]
    python scripts/studies.py estimate [--recipe decisive] [--parts ...]
    python scripts/studies.py run      [--recipe benchmark-long] [--parts ...] [--only NAME ...] [--jobs 1]

`--parts` takes parts of any study, or a study's name for all of its parts (`--parts
decisive`); without it, the parts of the study that runs on `--recipe` by default. `--recipe`
defaults to the first study's recipe (the paper's ablations). `--help` lists each study's parts;
each study's folder (study/<name>/) says what they are.

`run` queues the runs not yet exported with DVC's queue and exports each finished one into
results/ablation/<recipe>/<NAME>/ (study.runner): commit that folder. Finished runs are skipped,
so a study can run in parts. To stop: stop the call (Ctrl-C), then `dvc queue stop` (after the
running experiment); while the call runs, it starts DVC's worker again if it stops early.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from study.layout import results_folder
from study.recipes import RecipeError, recipe_overrides, set_value, with_recipe
from study.registry import studies, study_of_part, study_of_recipe
from study.runner import POLL_SECONDS, STALL_SECONDS, StudyError, only, run_study

PROJECT = Path(__file__).resolve().parents[1]


def parse() -> argparse.Namespace:
    registered = studies()
    parts = [part for study in registered.values() for part in study.parts]
    listing = "; ".join(f"{name}: {' '.join(study.parts)}" for name, study in registered.items())
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=("list", "estimate", "run"))
    parser.add_argument("--recipe", default=next(iter(registered.values())).recipe,
                        help="recipes/<name>.yaml")
    parser.add_argument("--parts", nargs="+", choices=[*parts, *registered],
                        help=f"parts, or a study's name for all of its parts ({listing})")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2],
                        help="finetuning seeds of the ablations' variants part (the first for "
                             "its others)")
    parser.add_argument("--only", nargs="+", metavar="NAME",
                        help="of the parts' runs, these only (names as `list` prints)")
    parser.add_argument("--jobs", type=int, default=1,
                        help="DVC queue workers (1: runs that share a pretraining train it once)")
    parser.add_argument("--poll-seconds", type=float, default=POLL_SECONDS,
                        help="seconds between looks at DVC's queue (default: %(default)s)")
    parser.add_argument("--restart-after", type=float, default=STALL_SECONDS,
                        help="seconds runs may wait queued with none running before the queue's "
                             "worker is started again (default: %(default)s)")
    return parser.parse_args()


def selected_parts(args: argparse.Namespace) -> dict[str, list[str]]:
    """study name -> its parts asked for, in the registry's order."""
    registered = studies()
    if not args.parts:
        study = study_of_recipe(args.recipe)
        if study is None:
            raise SystemExit(f"study: no study runs on recipe {args.recipe} by default: name "
                             f"its parts with --parts ({' '.join(registered)} or their parts)")
        return {study.name: list(study.default_parts)}
    asked = {}
    for word in args.parts:
        study = registered[word] if word in registered else study_of_part(word)
        words = study.parts if word in registered else (word,)
        asked.setdefault(study.name, [])
        asked[study.name] += [part for part in words if part not in asked[study.name]]
    return {name: asked[name] for name in registered if name in asked}


def main() -> int:
    args = parse()
    try:
        recipe = recipe_overrides(PROJECT, args.recipe)
    except RecipeError as error:
        raise SystemExit(f"study: {error}") from None
    folder = results_folder(PROJECT, args.recipe)
    registered = studies()
    asked = selected_parts(args)

    def plan() -> list[tuple[str, dict[str, object]]]:
        """The asked parts' runs, planned again after each export (a plan may depend on
        finished runs)."""
        planned = []
        for name, parts in asked.items():
            planned += registered[name].plan(parts, args.seeds, folder)
        planned = with_recipe(planned, recipe)
        if args.only:
            try:
                planned = only(planned, args.only)
            except ValueError as unknown:
                raise SystemExit(f"study: --only {unknown}: not a run of parts "
                                 f"{' '.join(args.parts or [])} (see `list`)") from None
        return planned

    if args.command == "estimate":
        estimating = {name: parts for name, parts in asked.items()
                      if registered[name].estimate is not None}
        if not estimating:
            raise SystemExit(f"study: no estimate for the parts of {' '.join(asked)}")
        for name, parts in estimating.items():
            print(registered[name].estimate(PROJECT, recipe, parts, args.only))
        return 0
    if args.command == "list":
        for name, overrides in plan():
            print(name, " ".join(f"{k}={set_value(v)}" for k, v in overrides.items()))
        for name in asked:
            if (note := registered[name].plan_note(folder)) is not None:
                print(note)
        return 0
    for name, parts in asked.items():
        if registered[name].before_queue is not None:
            registered[name].before_queue(PROJECT, folder, parts)
    shared = all(registered[name].shared_pretraining for name in asked)
    try:
        done = run_study(PROJECT, args.recipe, plan, jobs=args.jobs, shared_pretraining=shared,
                         pictured=lambda run: any(registered[name].pictured(run) for name in asked),
                         poll_seconds=args.poll_seconds, restart_after=args.restart_after)
    except StudyError as error:
        raise SystemExit(f"study: {error}") from None
    pages = " ; ".join(f"python scripts/report.py {name} --recipe {args.recipe}" for name in asked)
    print(f"study: {done} run(s) exported; commit {folder.relative_to(PROJECT)}, then: {pages}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
