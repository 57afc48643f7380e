"""Stage synth: render the embedded benchmark's pretraining and finetuning sets.

Reads params `synth`: the rig and scene settings (pipeline.datasets.synthetic.SynthConfig),
`workers`, and per set (`pretrain`, `finetune`) its number of images, seed and whether its
ground truth is sparse (e.g. `-S synth.finetune.sparse=true`: LiDAR-like ground truth for
finetuning and evaluation only; the pretraining set's files, and so everything trained on
them, stay as they are).
"""

import sys
from dataclasses import dataclass
from pathlib import Path

from params import load_params

from pipeline.config_dicts import (
    ConfigError,
    checked_value,
    config_from_dict,
    known_keys,
    reject_unknown_keys,
)
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.errors import exit_code_of

OUTPUTS = {"pretrain": Path("data/synth/pretrain"), "finetune": Path("data/synth/kitti")}
# SynthConfig fields that each set gives (synth.<set>), not the section itself
PER_SET_FIELDS = ("num_images", "seed", "sparse")


@dataclass(frozen=True)
class SynthSet:
    """`synth.pretrain` / `synth.finetune`: how many pairs, from which seed; sparse: ground
    truth on LiDAR-like scan lines only (true) or wherever the scene is not sky (false)."""

    images: int
    seed: int
    sparse: bool = False


def synth_configs(synth: dict) -> dict[str, SynthConfig]:
    """One SynthConfig per output set: the section's rig keys plus the set's images and seed."""
    rig_keys = set(known_keys(SynthConfig)) - set(PER_SET_FIELDS)
    reject_unknown_keys(synth, rig_keys | {"workers", *OUTPUTS}, "synth")
    rig = {key: value for key, value in synth.items() if key in rig_keys}
    configs = {}
    for name in OUTPUTS:
        chosen = config_from_dict(SynthSet, synth.get(name), f"synth.{name}")
        configs[name] = config_from_dict(
            SynthConfig, {**rig, "num_images": chosen.images, "seed": chosen.seed,
                          "sparse": chosen.sparse}, "synth")
    return configs


def main() -> int:
    synth = load_params()["synth"]
    configs = synth_configs(synth)
    workers = checked_value(synth.get("workers", 1), int, "synth.workers")
    if workers < 1:
        raise ConfigError(f"synth.workers must be >= 1 (render processes), got {workers}")
    for name, out_dir in OUTPUTS.items():
        config = configs[name]
        print(f"synth: {config.num_images} pairs of {config.height}x{config.width} -> {out_dir}")
        render_dataset(out_dir, config, workers=workers, replace=True)
    return 0


if __name__ == "__main__":
    sys.exit(exit_code_of(main, "stage synth"))
