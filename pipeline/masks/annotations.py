"""The synthetic benchmark's instance annotations as Mask R-CNN training targets.

The renderer writes, under its KITTI 2015 layout root, `annotations/<image_id>.json`
(`{"image_id", "height", "width", "instances": [{"id": k, "class": name, "box": [...]}]}`)
and `obj_map/<image_id>.png`, where instance k's mask is `obj_map == k`. Labels follow the
"vehicles" label space of `pipeline.masks.label_spaces` (1..K in VEHICLE_CLASSES order).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.io import DataFormatError, read_image, read_label_png
from pipeline.masks.label_spaces import VEHICLE_LABELS

LABEL_OF_CLASS = {name: label for label, name in VEHICLE_LABELS.items()}


@dataclass
class DetectionExample:
    """One left image with its instances: masks N x H x W bool, boxes N x 4, labels N."""

    image_id: str
    image: np.ndarray  # H x W x 3 uint8 RGB
    masks: np.ndarray
    boxes: np.ndarray  # float32 x0 y0 x1 y1, pixel bounds (x1, y1 exclusive)
    labels: np.ndarray  # int64


def annotation_path(root, image_id: str) -> Path:
    return Path(root) / "annotations" / f"{image_id}.json"


def read_annotation(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(
            path, "instance annotation not found (render the synthetic benchmark with `lrstereo synth`)"
        )
    try:
        annotation = json.loads(path.read_text())
        instances = annotation["instances"]
        incomplete = [instance for instance in instances if not {"id", "class"} <= set(instance)]
    except (json.JSONDecodeError, KeyError, TypeError) as error:
        raise DataFormatError(path, f"not an instance annotation file ({error!r})") from error
    if incomplete:
        raise DataFormatError(path, f"instances without 'id' or 'class': {incomplete[:3]}")
    for instance in instances:
        if instance["class"] not in LABEL_OF_CLASS:
            raise DataFormatError(
                path, f"unknown class {instance['class']!r}; expected one of {sorted(LABEL_OF_CLASS)}"
            )
    return annotation


def boxes_from_masks(masks: np.ndarray) -> np.ndarray:
    """Tight pixel bounds (x0, y0, x1, y1), x1/y1 exclusive, of each non-empty N x H x W mask."""
    boxes = np.zeros((len(masks), 4), np.float32)
    for index, mask in enumerate(masks):
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        boxes[index] = (cols[0], rows[0], cols[-1] + 1, rows[-1] + 1)
    return boxes


def load_detection_example(root, image_id: str) -> DetectionExample:
    """The left image and its visible instances (instances with no visible pixel are dropped).

    Boxes are recomputed from the masks, which are the ground truth; they agree with the
    annotation's boxes by the renderer's contract.
    """
    root = Path(root)
    annotation = read_annotation(annotation_path(root, image_id))
    image = read_image(root / "image_2" / f"{image_id}.png")
    obj_map_path = root / "obj_map" / f"{image_id}.png"
    obj_map = read_label_png(obj_map_path)
    if obj_map.shape != image.shape[:2]:
        raise DataFormatError(
            obj_map_path, f"shape {obj_map.shape} differs from its left image {image.shape[:2]}"
        )
    masks, labels = [], []
    for instance in annotation["instances"]:
        mask = obj_map == int(instance["id"])
        if mask.any():
            masks.append(mask)
            labels.append(LABEL_OF_CLASS[instance["class"]])
    masks = np.stack(masks) if masks else np.zeros((0, *obj_map.shape), bool)
    return DetectionExample(
        image_id=image_id,
        image=image,
        masks=masks,
        boxes=boxes_from_masks(masks),
        labels=np.asarray(labels, np.int64),
    )
