"""Every check the stages make of their params and of the files those name, run at once before
any stage: what `scripts/exp.py` asks before DVC touches the workspace.

    problems = params_problems(params)   # [] when every stage would start

Each stage's own records are built from `params` (its sections' types and values: a lambda
outside [0, 1], an unknown dataset kind), then the files they name are looked for: each
dataset's root read by its reader (not the synthetic sets, which the run renders), the
detector's weights (COCO's in torch's checkpoint cache, or a path), pretrain.init_weights.
Every problem is one line naming the key or the path; none stops the others being looked for.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path

from stage_params import (
    dataset_reader,
    dataset_section,
    eval_settings,
    mask_settings,
    runtime_settings,
)

from pipeline.config_dicts import ConfigError
from pipeline.errors import UserError
from pipeline.masks.detector import resolve_weights_path

STAGES = Path(__file__).resolve().parent


def load_stage(name: str):
    """stages/<name>.py as the module stage_<name>, loaded once by its path: a plain `import
    train` or `import evaluate` could find an installed package of that name first."""
    module_name = f"stage_{name}"
    if module_name not in sys.modules:
        spec = importlib.util.spec_from_file_location(module_name, STAGES / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        spec.loader.exec_module(module)
    return sys.modules[module_name]


# what a check raises for a bad value or a missing file (each says which in its message)
CHECK_ERRORS = (UserError, ConfigError, ValueError, TypeError, KeyError, FileNotFoundError)


def params_problems(params: dict) -> list[str]:
    """One line per problem a stage would stop at with `params` (see the module's doc)."""
    synth, train, detector_stage = (load_stage(name) for name in ("synth", "train", "detector"))
    problems: list[str] = []

    def check(what: str, step: Callable[[], object]) -> object | None:
        try:
            return step()
        except CHECK_ERRORS as error:
            problems.append(f"{what}: {error}")
            return None

    for name in params.get("data", {}):
        check(f"data.{name}", lambda name=name: dataset_section(params["data"], name))
    check("synth", lambda: synth.synth_configs(params["synth"]))
    check("masks", lambda: mask_settings(params))
    check("eval", lambda: eval_settings(params))
    check("runtime", lambda: runtime_settings(params))
    for phase in train.PHASES:
        configs = check(phase, lambda phase=phase: train.phase_configs(params, phase))
        if configs is not None:
            check(f"{phase}.init_weights",
                  lambda phase=phase, recipe=configs[2]: train.init_weights(params, phase, recipe))
    detector = check("detector", lambda: detector_stage.detector_config(params["detector"]))
    if detector is not None and detector[0] != "train":
        weights, recipe = detector
        check("detector.weights", lambda: resolve_weights_path(recipe.arch, weights))
    for name in ("pretrain", "finetune"):  # the roots a run reads rather than renders
        if name in params.get("data", {}):
            rendered = check(f"data.{name}", lambda name=name: synth.used(params, name))
            if rendered is False:
                check(f"data.{name}.root",
                      lambda name=name: dataset_reader(params["data"], name))
    return list(dict.fromkeys(problems))  # a section's problem once, though two checks meet it
