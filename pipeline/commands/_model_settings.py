"""The model-settings flags of `lrstereo predict` and `lrstereo export`.

A model.pt written by training records its settings; the original PSMNet's .tar (or a bare
state_dict) does not, so it is given them here. The channel count is `--model-width`, not
`--width`, because `--width` is an image's width in `export` and `synth`.
"""

from __future__ import annotations

import argparse

from pipeline.engine.model_loading import MODEL_SETTING_FLAGS, ORIGINAL_PSMNET
from pipeline.models.psmnet import VARIANTS


def flag_of(name: str) -> str:
    """The flag of a model setting, as MODEL_SETTING_FLAGS names it: '--model-width',
    '--align-corners' (whose --no- form argparse adds)."""
    return MODEL_SETTING_FLAGS[name].split("/")[0]


def argument_of(name: str) -> str:
    """Where argparse puts a model setting's flag: --model-width in args.model_width."""
    return flag_of(name).removeprefix("--").replace("-", "_")


def add_model_setting_arguments(parser: argparse.ArgumentParser) -> None:
    original = ORIGINAL_PSMNET
    settings = parser.add_argument_group(
        "model settings", "for a checkpoint that does not record them (the original PSMNet's "
                          ".tar): --maxdisp and --align-corners/--no-align-corners are needed, "
                          "the others default to the original's; a model.pt records its own, "
                          "and a flag given with it must agree")
    settings.add_argument(flag_of("maxdisp"), type=int, default=None, metavar="N",
                          help=f"disparity levels (the original's: {original.maxdisp})")
    settings.add_argument(flag_of("width"), type=int, default=None, metavar="N",
                          help=f"base channel count (default {original.width})")
    settings.add_argument(flag_of("num_hourglasses"), type=int, default=None, metavar="N",
                          help=f"hourglasses, 1..3 (default {original.num_hourglasses})")
    settings.add_argument(flag_of("variant"), choices=VARIANTS, default=None,
                          help=f"network variant (default {original.variant})")
    settings.add_argument(flag_of("align_corners"), action=argparse.BooleanOptionalAction,
                          default=None,
                          help="align_corners of the upsampling: the original's checkpoints "
                               "were trained with it (README 'Start from published weights')")
    settings.add_argument(flag_of("negate_cost"), action=argparse.BooleanOptionalAction,
                          default=None,
                          help="regress over softmax(-cost) (default: no, as the original)")


def given_model_settings(args: argparse.Namespace) -> dict:
    """The model-settings flags given, {ModelConfig field: value}."""
    given = {name: getattr(args, argument_of(name)) for name in MODEL_SETTING_FLAGS}
    return {name: value for name, value in given.items() if value is not None}
