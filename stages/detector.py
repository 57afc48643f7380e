"""Stage detector: the Mask R-CNN whose vehicle masks split the depth loss into fg and bg.

detector.weights = train: train a light Mask R-CNN from scratch on the instance annotations
of the synthetic pretraining set (data/synth/pretrain: the synthetic benchmark writes them, a
real dataset has none; the finetuning set stays unseen, so the masks stage's quality on it is a
held-out figure); a killed run started again resumes from its last checkpoint (CHECKPOINT).
coco, or a path: wrap those weights (torchvision's COCO Mask R-CNN, or a file of weights in
its label space; nothing is downloaded) in the same checkpoint format, or take a detector this
pipeline saved (another run's models/detector/model.pt) as it is, reading no image.
Reads params `detector` (weights, and pipeline.masks.detector_training.DetectorTrainConfig's
fields) and `runtime` (device, precision).
"""

import pickle
import sys
import time
from pathlib import Path

from portable_start import start_pinned_if_portable

start_pinned_if_portable(__name__)  # before torch and numpy load: their imports paid once

from stage_params import SYNTHETIC_SETS, apply_runtime_settings, load_params

from pipeline.config_dicts import ConfigError, config_from_dict
from pipeline.datasets import make_reader
from pipeline.errors import exit_code_of
from pipeline.masks.detector import (
    build_detector,
    detector_build_options,
    read_detector_checkpoint,
    save_detector,
)
from pipeline.masks.detector_training import DetectorTrainConfig, train_detector
from pipeline.masks.label_spaces import COCO_NUM_CLASSES
from pipeline.output_files import write_bytes, write_json
from pipeline.runtime import resolve_device

OUT = Path("models/detector/model.pt")
# Written during training, deleted at its end: a killed run started again resumes from it
# (pipeline.masks.detector_training's doc). Not a DVC output, as the masks stage's partial cache.
CHECKPOINT = Path("models/detector/training_checkpoint.pt")
METRICS = Path("results/detector/metrics.json")


def detector_config(section: dict) -> tuple[str, DetectorTrainConfig]:
    """`detector` as (weights, the training recipe); weights: train | coco | a path."""
    recipe = dict(section)
    weights = recipe.pop("weights", "train")
    if not isinstance(weights, str):
        raise ConfigError(f"detector.weights must be train, coco or a path, got {weights!r}")
    return weights, config_from_dict(DetectorTrainConfig, recipe, "detector")


def is_detector_file(path: Path) -> bool:
    """Whether `path` is a checkpoint save_detector wrote (rather than torchvision weights)."""
    try:
        read_detector_checkpoint(path)
    except (OSError, ValueError, RuntimeError, pickle.UnpicklingError):
        return False
    return True


def main() -> int:
    params = load_params()
    weights, config = detector_config(params["detector"])
    runtime = apply_runtime_settings(params)
    device = resolve_device(runtime.device)
    started = time.perf_counter()
    if weights == "train":
        reader = make_reader("kitti2015", SYNTHETIC_SETS["pretrain"])  # the synthetic layout
        train_detector(reader.root, reader.ids, config, device=device, out_path=OUT,
                       precision=runtime.precision, checkpoint_path=CHECKPOINT)
        # the precision training ran at: auto resolved, and fp32 where bf16 failed its check
        ran = read_detector_checkpoint(OUT)["metadata"]["precision"]
        summary = {"weights": "train", "arch": config.arch, "steps": config.steps,
                   "train_images": len(reader.ids), "precision": ran}
    elif weights != "coco" and is_detector_file(Path(weights)):
        # a detector this pipeline saved (another run's models/detector/model.pt): as it is
        write_bytes(OUT, Path(weights).read_bytes())
        summary = {"weights": str(weights), "arch": detector_build_options(OUT)["arch"]}
    else:
        model = build_detector(config.arch, COCO_NUM_CLASSES, weights=weights)
        save_detector(OUT, model, {"arch": config.arch, "num_classes": COCO_NUM_CLASSES},
                      metadata={"weights": str(weights)})
        summary = {"weights": str(weights), "arch": config.arch}
    # the wall time is not a result: it stays out of the metrics, whose bytes must repeat
    print(f"detector: done in {time.perf_counter() - started:.1f} s")
    write_json(METRICS, summary)
    return 0


if __name__ == "__main__":
    sys.exit(exit_code_of(main, "stage detector"))
