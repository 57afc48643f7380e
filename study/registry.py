"""Every study: the folders study/<name>/ whose __init__.py holds a STUDY (study.face), found by
looking, in name order. scripts/studies.py and scripts/report.py loop over these and name none."""

from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path

from study.face import Study


def studies() -> dict[str, Study]:
    """name -> Study, the folders' in name order."""
    found = {}
    for module in sorted(pkgutil.iter_modules([str(Path(__file__).parent)]),
                         key=lambda module: module.name):
        if module.ispkg:
            study = getattr(importlib.import_module(f"study.{module.name}"), "STUDY", None)
            if isinstance(study, Study):
                found[study.name] = study
    return found


def study_of_part(part: str) -> Study:
    """The study a part (a word of `studies.py --parts`) belongs to; KeyError where none."""
    for study in studies().values():
        if part in study.parts:
            return study
    raise KeyError(part)


def study_of_recipe(recipe: str) -> Study | None:
    """The study that runs on `recipe` by default, None where none does."""
    return next((study for study in studies().values() if study.recipe == recipe), None)
