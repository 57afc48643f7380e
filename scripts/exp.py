"""Run a named recipe as a DVC experiment: `dvc exp run` with the recipe's params.

    python scripts/exp.py RECIPE [any dvc exp run option ...]
    python scripts/exp.py paper -S data.finetune.root=/data/kitti2015/training
    python scripts/exp.py paper --queue -n paper-seed1 -S pretrain.seed=1    # then: dvc queue start
    python scripts/exp.py paper --print                                      # show the command only

A recipe is recipes/<RECIPE>.yaml, a set of params.yaml overrides (study.recipes); your own -S
options come after the recipe's and win.

Before DVC touches the workspace (and before a --queue run is queued), the params the
experiment will run with are checked as the stages check them, with the files they name
(stages/params_check.py: dataset roots, detector weights, init weights): every problem is
listed at once, and nothing runs, is queued or changes. A sweep (-S 'loss.lambda=0.2,0.4') is
checked value by value.
"""

from __future__ import annotations

import itertools
import shlex
import subprocess
import sys
from pathlib import Path

import yaml

from study.recipes import RecipeError, applied, recipe_overrides, set_flags

PROJECT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(PROJECT / "stages"))  # the stages' own checks, as they import them
SET_FLAGS = ("-S", "--set-param")


def split_top_level(text: str) -> list[str]:
    """'0.2,0.4' -> ['0.2', '0.4'] (a DVC sweep); commas inside [] or {} do not split."""
    parts, depth, current = [], 0, ""
    for char in text:
        depth += {"[": 1, "{": 1, "]": -1, "}": -1}.get(char, 0)
        if char == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += char
    return [*parts, current]


def user_settings(args: list[str]) -> list[dict[str, object]]:
    """The params each run of `dvc exp run ARGS` sets with -S (one dict per sweep point, each
    key's values taken in turn: every value is checked once), as dotted keys."""
    choices: dict[str, list[object]] = {}
    for flag, value in itertools.pairwise(args):
        if flag in SET_FLAGS and "=" in value:
            key, text = value.split("=", 1)
            choices[key.lstrip("+~")] = [yaml.safe_load(part) for part in split_top_level(text)]
    longest = max((len(values) for values in choices.values()), default=1)
    return [{key: values[min(index, len(values) - 1)] for key, values in choices.items()}
            for index in range(longest)]


def problems_of(name: str, rest: list[str]) -> list[str]:
    """What the stages would refuse in the runs `exp.py NAME REST` asks for (params_check)."""
    from params_check import params_problems
    from stage_params import load_params

    base = applied(load_params(PROJECT / "params.yaml"), recipe_overrides(PROJECT, name))
    found = []
    for settings in user_settings(rest):
        found += params_problems(applied(base, settings))
    return list(dict.fromkeys(found))


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    try:
        flags = set_flags(recipe_overrides(PROJECT, name))
    except RecipeError as error:
        print(f"exp: {error}", file=sys.stderr)
        return 1
    shown = "--print" in rest
    command = ["dvc", "exp", "run", *flags, *[arg for arg in rest if arg != "--print"]]
    print(shlex.join(command), flush=True)
    if shown:
        return 0
    problems = problems_of(name, rest)
    if problems:
        print(f"exp: the recipe {name} cannot run as given; nothing was run, queued or "
              f"changed:\n" + "\n".join(f"  - {line}" for line in problems), file=sys.stderr)
        return 1
    return subprocess.run(command, cwd=PROJECT, check=False).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
