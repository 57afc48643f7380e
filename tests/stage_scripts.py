"""The stage scripts (stages/*.py) as modules for the tests, under names no installed package has.

DVC runs `python stages/<stage>.py`, so a stage finds its helpers (`stage_params`,
`dvclive_logger`) on its own folder; `load_stage("train")` puts that folder on sys.path the same
way and imports stages/train.py as the module `stage_train` (a plain `import evaluate` would
find PyPI's `evaluate` first where it is installed).
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

STAGES = Path(__file__).resolve().parents[1] / "stages"
if str(STAGES) not in sys.path:
    sys.path.insert(0, str(STAGES))

from params_check import load_stage, params_problems  # noqa: F401 (load_stage: the tests' way in)

from pipeline.config_dicts import ConfigError


def stage_module(name: str):
    """A helper module of the stages (stage_params, dvclive_logger), as the stages import it."""
    return importlib.import_module(name)


def build_stage_configs(params: dict) -> None:
    """Build every record the stages build from `params` (what each stage checks first);
    ConfigError listing what they refuse (stages/params_check.py; the files they name aside)."""
    problems = [line for line in params_problems(params)
                if ".root:" not in line and ".weights:" not in line]
    if problems:
        raise ConfigError("; ".join(problems))
