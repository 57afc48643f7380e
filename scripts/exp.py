"""Run a named recipe as a DVC experiment: `dvc exp run` with the recipe's params.

    python scripts/exp.py RECIPE [any dvc exp run option ...]
    python scripts/exp.py paper -S data.finetune.root=/data/kitti2015/training
    python scripts/exp.py paper --queue -n paper-seed1 -S pretrain.seed=1    # then: dvc queue start
    python scripts/exp.py paper --print                                      # show the command only

A recipe is recipes/<RECIPE>.yaml, a set of params.yaml overrides (study.recipes); your own -S
options come after the recipe's and win.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

from study.recipes import RecipeError, recipe_overrides, set_flags

PROJECT = Path(__file__).resolve().parents[1]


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
    return 0 if shown else subprocess.run(command, cwd=PROJECT, check=False).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
