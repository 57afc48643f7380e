"""A checkpoint's model, rebuilt with its settings: `load_model` and the model settings it
checks (`lrstereo predict`, `lrstereo export`, the evaluate stage and the Python API).

A model.pt written by the trainer records its settings (`model_config`); any setting also given
must agree. A checkpoint without them, such as the original PSMNet release's .tar, is built
from the settings given (`MODEL_SETTING_FLAGS`; at least `REQUIRED_MODEL_SETTINGS`, the rest
default to the original's, `ORIGINAL_PSMNET`); where its tensors do not fit them, the error
names the settings they show and the flags that give them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import torch

from pipeline.engine.training_config import ModelConfig, build_model
from pipeline.errors import UserError
from pipeline.models import CheckpointError, load_psmnet_checkpoint
from pipeline.models.weights import read_checkpoint_file, read_state_dict, state_settings

# lrstereo predict's and export's flag of each model setting (ModelConfig's fields), as errors
# name them (pipeline/commands/_model_settings.py).
MODEL_SETTING_FLAGS = {
    "maxdisp": "--maxdisp",
    "width": "--model-width",
    "num_hourglasses": "--num-hourglasses",
    "variant": "--variant",
    "align_corners": "--align-corners/--no-align-corners",
    "negate_cost": "--negate-cost/--no-negate-cost",
}
# What a checkpoint without a model_config (the original PSMNet's .tar, a bare state_dict) must
# be given: settings its tensors do not show that change the output. The others default to
# the original release's (width 32, 3 hourglasses, stackhourglass, negate_cost false); a width,
# hourglass count or variant its tensors do not fit fails loading, naming what they show.
REQUIRED_MODEL_SETTINGS = ("maxdisp", "align_corners")
# The original release's published checkpoints (pipeline.models.weights, README "Start from
# published weights"); align_corners True is how its author trained them.
ORIGINAL_PSMNET = ModelConfig(maxdisp=192, width=32, num_hourglasses=3,
                              variant="stackhourglass", align_corners=True, negate_cost=False)


class ModelSettingsError(UserError, ValueError):
    """Model settings given for a checkpoint are unknown, of the wrong type, cannot be built, or
    differ from those its model.pt records."""


def _and(items) -> str:
    items = list(items)
    return ", ".join(items[:-1]) + (" and " if len(items) > 1 else "") + items[-1]


def _named(names) -> str:
    return _and(f"{name} ({MODEL_SETTING_FLAGS[name]})" for name in names)


def _flag(name: str, value) -> str:
    """The lrstereo predict flag that gives `value`: '--align-corners', '--no-negate-cost'."""
    flag = MODEL_SETTING_FLAGS[name].split("/")
    return (flag[0] if value else flag[1]) if isinstance(value, bool) else flag[0]


def _listed(config: ModelConfig, names) -> str:
    return ", ".join(f"{name} {getattr(config, name)}" for name in names)


def checked_model_settings(settings: Mapping | None) -> dict:
    """The settings given (None values dropped), each a known ModelConfig field of its type;
    ModelSettingsError naming the setting (and its flag) otherwise."""
    given = {name: value for name, value in (settings or {}).items() if value is not None}
    unknown = sorted(set(given) - set(MODEL_SETTING_FLAGS))
    if unknown:
        raise ModelSettingsError(f"unknown model setting {', '.join(map(str, unknown))}: the "
                                 f"settings are {', '.join(MODEL_SETTING_FLAGS)}")
    defaults = ModelConfig()
    for name, value in given.items():
        wanted = type(getattr(defaults, name))
        if not isinstance(value, wanted) or (wanted is int and isinstance(value, bool)):
            raise ModelSettingsError(f"the model setting {_named([name])} must be a "
                                     f"{wanted.__name__}, got {value!r}")
    return given


def _model_config(checkpoint, given: dict) -> tuple[ModelConfig, bool]:
    """The settings to build `checkpoint`'s model with, and whether the file recorded them."""
    saved = read_checkpoint_file(checkpoint, "train one, or fix the path")
    stored = saved.get("model_config") if isinstance(saved, dict) else None
    if not isinstance(stored, dict):
        missing = [name for name in REQUIRED_MODEL_SETTINGS if name not in given]
        if missing:
            defaulted = [name for name in MODEL_SETTING_FLAGS
                         if name not in REQUIRED_MODEL_SETTINGS]
            raise CheckpointError(
                checkpoint, "holds no 'model_config' (not a model.pt written by the trainer, "
                f"e.g. the original PSMNet's .tar), so give its model settings {_named(missing)} "
                f"(the original's: {_listed(ORIGINAL_PSMNET, missing)}); the others default to "
                f"the original's ({_listed(ORIGINAL_PSMNET, defaulted)})"
            )
        try:
            return replace(ORIGINAL_PSMNET, **given), False
        except ValueError as error:  # e.g. a maxdisp of 100 given: ModelConfig refuses it
            raise ModelSettingsError(f"the model settings given for {checkpoint} cannot be "
                                     f"built: {error} ({_named(given)})") from None
    unknown = sorted(set(stored) - set(ModelConfig.__dataclass_fields__))
    if unknown:
        raise CheckpointError(checkpoint, f"model_config holds settings this version does not "
                                          f"know ({', '.join(unknown)}): it was written by "
                                          "another version of the project")
    try:
        model_config = ModelConfig(**stored)
    except (TypeError, ValueError) as error:  # e.g. a width of 0 in an edited file
        raise CheckpointError(checkpoint, f"model_config cannot be built: {error}") from None
    differing = [name for name in MODEL_SETTING_FLAGS
                 if name in given and given[name] != getattr(model_config, name)]
    if differing:
        given_ones = _and(f"{name} {given[name]} ({_flag(name, given[name])})"
                          for name in differing)
        were, them = ("was", "it") if len(differing) == 1 else ("were", "them")
        raise ModelSettingsError(
            f"{checkpoint} records its model settings ({_listed(model_config, differing)}), but "
            f"{given_ones} {were} given: leave {them} out, a model.pt runs with the settings it "
            "was trained with"
        )
    return model_config, True


def load_model(checkpoint, device: torch.device | str = "cpu",
               settings: Mapping | None = None) -> tuple[torch.nn.Module, ModelConfig]:
    """The model of a checkpoint, in eval mode on `device`, and its settings.

    A model.pt written by the trainer is rebuilt from its model_config; `settings` given with
    it must agree. A checkpoint without a model_config (the original PSMNet's .tar, a bare
    state_dict) is built from `settings` ({ModelConfig field: value}, None = not given): at
    least REQUIRED_MODEL_SETTINGS, the rest the original's (ORIGINAL_PSMNET).

    Raises CheckpointError naming the file when it is neither, or does not fit the settings it
    stores or is given; ModelSettingsError for settings that cannot be used.
    """
    given = checked_model_settings(settings)
    model_config, recorded = _model_config(checkpoint, given)
    model = build_model(model_config)
    try:
        load_psmnet_checkpoint(checkpoint, model, strict=True)
    except CheckpointError as error:
        if recorded:
            raise
        raise CheckpointError(checkpoint, _settings_hint(checkpoint, model_config, given,
                                                         error.problem)) from None
    return model.to(device).eval(), model_config


def _settings_hint(checkpoint, model_config: ModelConfig, given: dict, problem: str) -> str:
    """Why a checkpoint without a model_config does not fit the settings given: the settings
    its tensors show that differ (with the flags that give them), else `problem` as it is."""
    shown = state_settings(read_state_dict(checkpoint))
    if shown.get("variant") == "basic":  # the basic variant has no hourglasses to compare
        shown.pop("num_hourglasses", None)
    differing = [name for name in MODEL_SETTING_FLAGS
                 if name in shown and shown[name] != getattr(model_config, name)]
    if not differing:
        return f"{problem}; it does not fit the model settings given"
    defaulted = [name for name in differing if name not in given]
    return (f"its tensors are of {_and(f'{name} {shown[name]}' for name in differing)}, but the "
            f"model was built with {_listed(model_config, differing)}"
            + (f" ({_and(defaulted)}: the original's, by default)" if defaulted else "")
            + f": give {' '.join(f'{_flag(name, shown[name])} {shown[name]}' for name in differing)}")
