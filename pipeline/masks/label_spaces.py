"""The one class map from detector label spaces to the paper's vehicle classes.

Two label spaces occur:

- "coco": torchvision's COCO-trained Mask R-CNN, 91 ids (0 = background). Its vehicle ids are
  bicycle 2, car 3, motorcycle 4, bus 6, truck 8. COCO has no van; train (7) is not one of the
  paper's vehicle classes, so it is never foreground.
- "vehicles": the detector trained here on the synthetic benchmark, labels 1..K in the order of
  `pipeline.classes.VEHICLE_CLASSES` (0 = background).
"""

from __future__ import annotations

from pipeline.classes import VEHICLE_CLASSES

COCO_VEHICLE_LABELS = {2: "bicycle", 3: "car", 4: "motorcycle", 6: "bus", 8: "truck"}
COCO_NUM_CLASSES = 91  # torchvision's COCO label space, background included

VEHICLE_LABELS = {index + 1: name for index, name in enumerate(VEHICLE_CLASSES)}
VEHICLE_NUM_CLASSES = len(VEHICLE_CLASSES) + 1  # background included

LABEL_SPACES = {"coco": COCO_VEHICLE_LABELS, "vehicles": VEHICLE_LABELS}
NUM_CLASSES = {"coco": COCO_NUM_CLASSES, "vehicles": VEHICLE_NUM_CLASSES}


def vehicle_label_map(label_space: str) -> dict[int, str]:
    """Detector label -> vehicle class name, for the labels of `label_space` that are vehicles."""
    if label_space not in LABEL_SPACES:
        raise ValueError(
            f"unknown detector label space {label_space!r}; use one of {sorted(LABEL_SPACES)}"
        )
    return dict(LABEL_SPACES[label_space])


def label_names(labels, label_space: str) -> list[str | None]:
    """Vehicle class name of each detector label; None for labels that are not vehicles."""
    label_map = vehicle_label_map(label_space)
    return [label_map.get(int(label)) for label in labels]


def foreground_labels(class_names, label_space: str) -> list[int]:
    """The sorted detector labels that count as foreground for the given vehicle class names.

    `class_names` comes from params (a subset of VEHICLE_CLASSES). A name outside
    VEHICLE_CLASSES is an error; a vehicle class the label space lacks (van in COCO) simply
    selects nothing.
    """
    unknown = [name for name in class_names if name not in VEHICLE_CLASSES]
    if unknown:
        raise ValueError(
            f"unknown foreground classes {unknown}; choose from {list(VEHICLE_CLASSES)}"
        )
    wanted = set(class_names)
    return sorted(label for label, name in vehicle_label_map(label_space).items() if name in wanted)


def label_space_of(num_classes: int) -> str:
    """The label space of a detector with `num_classes` outputs (background included)."""
    for label_space, count in NUM_CLASSES.items():
        if count == num_classes:
            return label_space
    raise ValueError(
        f"a detector with {num_classes} classes matches no known label space "
        f"({ {name: count for name, count in NUM_CLASSES.items()} }): use COCO-trained weights "
        f"or a detector trained by the detector stage"
    )
