"""Stages synth@pretrain and synth@finetune: render one set of the embedded benchmark
(`python stages/synth.py SET`), where the params use it.

Reads params `synth`: the rig and scene settings (pipeline.datasets.synthetic.SynthConfig),
`workers`, and per set (`pretrain`, `finetune`) its number of images, seed and whether its
ground truth is sparse (e.g. `-S synth.finetune.sparse=true`: LiDAR-like ground truth for
finetuning and evaluation only; the pretraining set's files, and so everything trained on
them, stay as they are); and `data.<SET>.root` and `detector.weights`, which say whether the
set is used: it is when data.<SET>.root is its folder, and the pretraining set also when the
detector trains on its instance annotations (detector.weights: train). A set no stage reads
(a run on real data) is not rendered: its folder holds only a note saying why, so that the
stages after it do not hash or read images they do not use.
"""

import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from portable_start import start_pinned_if_portable

start_pinned_if_portable(__name__)  # before torch and numpy load: their imports paid once

from stage_params import SYNTHETIC_SETS, dataset_section, load_params, pin_kernels

from pipeline.config_dicts import (
    ConfigError,
    checked_value,
    config_from_dict,
    known_keys,
    reject_unknown_keys,
)
from pipeline.datasets.synthetic import SynthConfig, render_dataset
from pipeline.errors import exit_code_of
from pipeline.output_files import write_text

OUTPUTS = SYNTHETIC_SETS
# what a set's folder holds when no stage of the run reads it
UNUSED_NOTE = "NOT_RENDERED.txt"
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


def used(params: dict, name: str) -> bool:
    """Whether the run reads the synthetic set `name` (see the module's doc)."""
    root = Path(dataset_section(params["data"], name).root)
    if root.resolve() == OUTPUTS[name].resolve():
        return True
    return name == "pretrain" and params["detector"].get("weights", "train") == "train"


def write_unused(out_dir: Path, name: str) -> None:
    """The folder of a set no stage reads: a note, no images."""
    note = (f"The synthetic {name} set is not rendered: data.{name}.root points elsewhere"
            + (" and the detector does not train on it" if name == "pretrain" else "") + ".\n")
    if out_dir.exists():
        shutil.rmtree(out_dir)
    write_text(out_dir / UNUSED_NOTE, note)


def main(name: str) -> int:
    params = load_params()
    pin_kernels(params)  # numpy's SIMD loops render the images
    synth = params["synth"]
    config = synth_configs(synth)[name]
    workers = checked_value(synth.get("workers", 1), int, "synth.workers")
    if workers < 1:
        raise ConfigError(f"synth.workers must be >= 1 (render processes), got {workers}")
    out_dir = OUTPUTS[name]
    if not used(params, name):
        print(f"synth: the {name} set is not used by this run's params; not rendered")
        write_unused(out_dir, name)
        return 0
    print(f"synth: {config.num_images} pairs of {config.height}x{config.width} -> {out_dir}")
    render_dataset(out_dir, config, workers=workers, replace=True)
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in OUTPUTS:
        sys.exit(f"usage: python stages/synth.py {{{'|'.join(OUTPUTS)}}}")
    sys.exit(exit_code_of(lambda: main(sys.argv[1]), f"stage synth@{sys.argv[1]}"))
