"""The one face of a study: what scripts/studies.py runs and scripts/report.py writes of it.

A study is a folder study/<name>/ whose __init__.py holds `STUDY = Study(...)`, and a recipe
(recipes/<recipe>.yaml); study.registry finds it. Nothing outside the folder names it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

# a plan: (name, params.yaml overrides) of every DVC experiment, in running order
Plan = list[tuple[str, dict[str, object]]]


def no_note(folder: Path) -> str | None:
    return None


def nothing_pictured(name: str) -> bool:
    return False


@dataclass(frozen=True)
class Study:
    """name: the word `report.py NAME` and `studies.py --parts NAME` take; recipe: the recipe it
    runs on by default; parts: its parts, each a word of `--parts`; default_parts: what runs
    when `--parts` is not given.

    plan(parts, seeds, folder): the runs of `parts` (seeds: the finetuning seeds asked for;
    folder: its results, for plans that depend on finished runs).
    page(project, recipe, out): writes its page (to `out` where given) and figures, returns the
    page's path; SystemExit with the command to run first where there is nothing to report.
    shared_pretraining: whether its runs share one pretraining (exported once, to pretrained/).
    pictured(name): whether the page shows that run's error map.
    before_queue(project, folder, parts): its runs that are no DVC experiment, made first.
    estimate(project, recipe, parts, names): words on what the runs will cost, or None.
    plan_note(folder): a line `studies.py list` adds under the plan, or None.
    add_commands(commands, project): `report.py` subcommands of its own beyond its page, each
    added to the argparse subparsers `commands` with set_defaults(handler=function of args).
    """

    name: str
    recipe: str
    parts: tuple[str, ...]
    default_parts: tuple[str, ...]
    plan: Callable[[list[str], list[int], Path], Plan]
    page: Callable[[Path, str, Path | None], Path]
    shared_pretraining: bool = True
    pictured: Callable[[str], bool] = nothing_pictured
    before_queue: Callable[[Path, Path, list[str]], None] | None = None
    estimate: Callable[[Path, dict, list[str], list[str] | None], str] | None = None
    plan_note: Callable[[Path], str | None] = no_note
    add_commands: Callable[[object, Path], None] | None = None
