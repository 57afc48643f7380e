"""The stage scripts (stages/*.py) as modules for the tests, under names no installed package has.

DVC runs `python stages/<stage>.py`, so a stage finds its helpers (`stage_params`,
`dvclive_logger`) on its own folder; `load_stage("train")` puts that folder on sys.path the same
way and imports stages/train.py as the module `stage_train` (a plain `import evaluate` would
find PyPI's `evaluate` first where it is installed).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

STAGES = Path(__file__).resolve().parents[1] / "stages"
if str(STAGES) not in sys.path:
    sys.path.insert(0, str(STAGES))


def load_stage(name: str):
    """stages/<name>.py as the module stage_<name> (loaded once)."""
    module_name = f"stage_{name}"
    if module_name not in sys.modules:
        spec = importlib.util.spec_from_file_location(module_name, STAGES / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        spec.loader.exec_module(module)
    return sys.modules[module_name]


def stage_module(name: str):
    """A helper module of the stages (stage_params, dvclive_logger), as the stages import it."""
    return importlib.import_module(name)


def build_stage_configs(params: dict) -> None:
    """Build every record the stages build from `params` (what each stage checks first)."""
    stage_params = stage_module("stage_params")
    synth, detector, train = (load_stage(name) for name in ("synth", "detector", "train"))
    for dataset in params["data"]:
        stage_params.dataset_section(params["data"], dataset)
    synth.synth_configs(params["synth"])
    detector.detector_config(params["detector"])
    stage_params.mask_settings(params)
    stage_params.eval_settings(params)
    stage_params.runtime_settings(params)
    for phase in train.PHASES:
        train.phase_configs(params, phase)
