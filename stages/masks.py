"""Stage masks@<dataset>: cache the detector's vehicle masks for every left image in HDF5.

`python stages/masks.py pretrain` reads data.pretrain, writes data/masks/pretrain.h5 and, where
the dataset has ground-truth foreground (obj_map), the masks' IoU / precision / recall.
"""

import sys
from pathlib import Path

from portable_start import start_pinned_if_portable

start_pinned_if_portable(__name__)  # before torch and numpy load: their imports paid once

from stage_params import apply_runtime_settings, dataset_reader, load_params, mask_settings

from pipeline.errors import exit_code_of
from pipeline.masks.detector import (
    MissingWeightsError,
    detector_build_options,
    load_detector,
    weights_fingerprint,
)
from pipeline.masks.label_spaces import foreground_labels, label_space_of
from pipeline.masks.mask_cache_writer import write_mask_cache
from pipeline.masks.quality import mask_quality
from pipeline.masks.store import MaskStore, cache_attrs
from pipeline.output_files import write_json
from pipeline.runtime import resolve_device

DETECTOR = Path("models/detector/model.pt")
HINTS = {MissingWeightsError: "`dvc repro detector` trains the detector this stage uses"}


def main(name: str) -> int:
    params = load_params()
    runtime = apply_runtime_settings(params)
    settings = mask_settings(params)
    reader = dataset_reader(params["data"], name)
    build_options = detector_build_options(DETECTOR)
    label_space = label_space_of(build_options["num_classes"])
    height, width = reader[0].left.shape[:2]
    # Detect at the images' own size: torchvision's default resize makes small images huge.
    detector = load_detector(DETECTOR, min_size=min(height, width), max_size=max(height, width),
                             box_score_thresh=settings.score_threshold)
    attrs = cache_attrs(build_options["arch"], weights_fingerprint(DETECTOR),
                        settings.score_threshold, settings.mask_threshold,
                        settings.classes, label_space)
    out = Path("data/masks") / f"{name}.h5"
    write_mask_cache(detector, reader, out, attrs, batch_size=settings.batch_size,
                     device=resolve_device(runtime.device), precision=runtime.precision,
                     score_threshold=settings.score_threshold,
                     mask_threshold=settings.mask_threshold,
                     foreground_labels=foreground_labels(settings.classes, label_space))
    quality = {"images": len(reader)}
    if reader[0].foreground is not None:
        quality = mask_quality(MaskStore(out), reader, progress=True)
    write_json(Path("results/masks") / name / "metrics.json", quality)
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python stages/masks.py DATASET   (a key of params.yaml's data section)")
    sys.exit(exit_code_of(lambda: main(sys.argv[1]), f"stage masks@{sys.argv[1]}", HINTS))
