"""Stage detector: the Mask R-CNN whose vehicle masks split the depth loss into fg and bg.

detector.weights = train: train a light Mask R-CNN from scratch on the pretraining set's
instance annotations (the synthetic benchmark writes them; the finetuning set stays unseen, so
the masks stage's quality on it is a held-out figure). coco, or a path: wrap those weights
(torchvision's COCO Mask R-CNN; nothing is downloaded) in the same checkpoint format.
"""

import json
import sys
import time
from pathlib import Path

import yaml

from pipeline.configs import config_from_dict
from pipeline.datasets import reader_from_section
from pipeline.engine.config import resolve_device
from pipeline.masks.classes import COCO_NUM_CLASSES
from pipeline.masks.detector import build_detector, save_detector
from pipeline.masks.train import DetectorTrainConfig, train_detector

OUT = Path("models/detector/model.pt")
METRICS = Path("results/detector/metrics.json")


def main() -> int:
    params = yaml.safe_load(Path("params.yaml").read_text())
    settings = dict(params["detector"])
    weights = settings.pop("weights")
    device = resolve_device(params["runtime"]["device"])
    started = time.perf_counter()
    if weights == "train":
        data = params["data"]["pretrain"]
        reader = reader_from_section(data, "train_split")
        config = config_from_dict(DetectorTrainConfig, settings, "detector")
        train_detector(data["root"], reader.ids, config, device=device, out_path=OUT)
        summary = {"weights": "train", "arch": config.arch, "steps": config.steps,
                   "train_images": len(reader.ids)}
    else:
        model = build_detector(settings["arch"], COCO_NUM_CLASSES, weights=weights)
        save_detector(OUT, model, {"arch": settings["arch"], "num_classes": COCO_NUM_CLASSES},
                      metadata={"weights": str(weights)})
        summary = {"weights": str(weights), "arch": settings["arch"]}
    summary["seconds"] = round(time.perf_counter() - started, 1)
    METRICS.parent.mkdir(parents=True, exist_ok=True)
    METRICS.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
