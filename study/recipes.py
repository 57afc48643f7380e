"""Named sets of params: recipes/<name>.yaml, each a set of params.yaml overrides, applied to
`dvc exp run` as -S flags. One mechanism for the paper's recipe a user runs and for the studies'
recipes (`python scripts/studies.py run --recipe NAME`).

    python scripts/exp.py paper -S data.finetune.root=/data/kitti2015/training   # = dvc exp run -S ...

A recipe file is nested YAML as params.yaml is (`pretrain: {epochs: 10}`); dicts merge into
params.yaml, every other value (lists included) replaces. Its keys are sent as `-S ++key=value`
(Hydra's override grammar, which DVC's -S speaks): set whether or not params.yaml has the key.
"""

from __future__ import annotations

import copy
from pathlib import Path

import yaml

RECIPES = Path("recipes")


class RecipeError(ValueError):
    """A recipe that does not exist or does not parse."""


def recipe_path(project: Path, name: str) -> Path:
    return project / RECIPES / f"{name}.yaml"


def known_recipes(project: Path) -> list[str]:
    return sorted(path.stem for path in (project / RECIPES).glob("*.yaml"))


def flatten(overrides: dict, prefix: str = "") -> dict[str, object]:
    """{"a": {"b": 1}} -> {"a.b": 1}: nested overrides as dotted params keys."""
    flat = {}
    for key, value in overrides.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def recipe_overrides(project: Path, name: str) -> dict[str, object]:
    """recipes/<name>.yaml as dotted params keys; RecipeError naming the recipes there when it
    does not exist or is not a mapping."""
    path = recipe_path(project, name)
    if not path.is_file():
        raise RecipeError(f"no recipe {path.relative_to(project)}; recipes: "
                          f"{', '.join(known_recipes(project)) or 'none'}")
    loaded = yaml.safe_load(path.read_text()) or {}
    if not isinstance(loaded, dict):
        raise RecipeError(f"{path}: a recipe is a mapping of params.yaml sections, got "
                          f"{type(loaded).__name__}")
    return flatten(loaded)


def set_value(value: object) -> str:
    """A value in `-S key=value` form (YAML flow style: lists as [a, b], {} for an empty dict)."""
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("\n...")


def set_flags(overrides: dict[str, object]) -> list[str]:
    """`dvc exp run` flags setting `overrides` (dotted keys), added where params.yaml lacks
    them."""
    flags = []
    for key, value in overrides.items():
        flags += ["-S", f"++{key}={set_value(value)}"]
    return flags


def with_recipe(planned, recipe: dict[str, object]) -> list[tuple[str, dict[str, object]]]:
    """Each planned run's overrides on top of the recipe's."""
    return [(name, {**recipe, **overrides}) for name, overrides in planned]


def applied(params: dict, overrides: dict[str, object]) -> dict:
    """params.yaml's content with dotted `overrides` applied, as `dvc exp run -S ++` does."""
    result = copy.deepcopy(params)
    for key, value in overrides.items():
        *sections, last = key.split(".")
        node = result
        for section in sections:
            node = node.setdefault(section, {})
        node[last] = copy.deepcopy(value)
    return result
