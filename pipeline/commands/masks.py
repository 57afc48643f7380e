"""`lrstereo masks`: the vehicle masks of a folder of images, in the masks stage's HDF5 cache.

    lrstereo masks --images DIR --out masks.h5 --weights coco|DETECTOR_FILE
                   [--arch resnet50_fpn] [--classes car,truck,van,bus,bicycle,motorcycle]
                   [--score-threshold 0.5] [--mask-threshold 0.5] [--batch-size 1]
                   [--device auto] [--precision auto] [--overwrite] [--quiet]

Every .png, .jpg and .jpeg directly in DIR is one image, its id the file name without the
extension. The cache is the masks stage's, written by the same code (pipeline.masks.mask_cache_writer):
per image the union mask of the kept vehicle instances and their boxes, scores and labels, and
the detector settings as attributes (pipeline.masks.store; read it with MaskStore). Like the
stage, a run is resumable (OUT.partial.h5) and OUT is written atomically. An existing OUT is
replaced only when it is a mask cache made with the same settings of no other images than
these (a run that makes it again, or adds images put in DIR since); any other file there is
refused, before the detector runs, unless --overwrite is given.

--weights:
- coco: torchvision's COCO Mask R-CNN of --arch (resnet50_fpn, the paper's detector, or
  resnet50_fpn_v2), read from torch's checkpoint cache ($TORCH_HOME/hub/checkpoints/, e.g.
  maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth). Nothing is downloaded; a missing file is named.
- a file: a detector checkpoint of the detector stage (models/detector/model.pt, written by
  `save_detector`; it records its own arch, so --arch may be left out), or a torchvision Mask
  R-CNN state_dict of --arch (bare or under "state_dict") with COCO's 91 classes or the 7 of
  the detector trained here (pipeline.masks.label_spaces).

Detection runs at the size of the first image, as in the masks stage (torchvision's default
resize would blow small images up); images of another size are scaled into those bounds by the
detector, and their masks come back at their own size.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.classes import VEHICLE_CLASSES
from pipeline.errors import UserError
from pipeline.io import read_image
from pipeline.masks.detector import (
    ARCHS,
    COCO_WEIGHTS,
    build_detector,
    coco_weights_path,
    load_detector,
    weights_fingerprint,
)
from pipeline.masks.label_spaces import (
    COCO_NUM_CLASSES,
    foreground_labels,
    label_space_of,
    vehicle_label_map,
)
from pipeline.masks.mask_cache_writer import (
    cache_replacement_problem,
    mask_cache_settings,
    write_mask_cache,
)
from pipeline.masks.store import MaskStore, cache_attrs
from pipeline.models.weights import read_checkpoint_file
from pipeline.output_files import check_output_file
from pipeline.runtime import DEVICE_CHOICES, PRECISION_CHOICES, resolve_device, resolve_precision

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
DEFAULT_ARCH = "resnet50_fpn"  # the paper's off-the-shelf detector
# The box classifier of every torchvision Mask R-CNN: its rows are the classes (background too).
CLASS_COUNT_KEY = "roi_heads.box_predictor.cls_score.weight"


class MasksArgumentError(UserError, ValueError):
    """An argument of `lrstereo masks` cannot be used."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--images", required=True, type=Path,
                        help="folder of images (.png, .jpg, .jpeg); an image's id is its file "
                             "name without the extension")
    parser.add_argument("--out", required=True, type=Path, help="mask cache to write (HDF5)")
    parser.add_argument("--weights", required=True,
                        help="coco (torchvision's COCO weights from torch's checkpoint cache), "
                             "or a detector file: the detector stage's model.pt or a "
                             "torchvision Mask R-CNN state_dict")
    parser.add_argument("--arch", choices=ARCHS, default=None,
                        help=f"detector architecture (default: {DEFAULT_ARCH}; a detector "
                             "stage checkpoint brings its own)")
    parser.add_argument("--classes", default=",".join(VEHICLE_CLASSES),
                        help="comma-separated vehicle classes that count as foreground "
                             f"(default: all, the paper's: {','.join(VEHICLE_CLASSES)})")
    parser.add_argument("--score-threshold", type=float, default=0.5,
                        help="keep instances scoring at least this (default 0.5)")
    parser.add_argument("--mask-threshold", type=float, default=0.5,
                        help="mask probability from which a pixel is foreground (default 0.5)")
    parser.add_argument("--batch-size", type=int, default=1,
                        help="images per detector call (default 1)")
    parser.add_argument("--device", choices=DEVICE_CHOICES, default="auto",
                        help="auto: the GPU when there is one (default)")
    parser.add_argument("--precision", choices=PRECISION_CHOICES, default="auto",
                        help="auto (default: fp16 on CUDA, bf16 on a CPU with bf16 in "
                             "hardware, else fp32), fp32, bf16 or fp16 (CUDA only)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace --out even when it is not a mask cache of these settings "
                             "and of no other images (default: refuse)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def image_paths_in(folder: Path) -> dict[str, Path]:
    """Image id -> file of every image directly in `folder`, in id order."""
    if not folder.is_dir():
        raise MasksArgumentError(f"--images {folder}: no such folder")
    paths: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        if not (path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES):
            continue
        if path.stem in paths:
            raise MasksArgumentError(f"--images {folder}: {paths[path.stem].name} and "
                                     f"{path.name} would both be image {path.stem!r}; keep one")
        paths[path.stem] = path
    if not paths:
        raise MasksArgumentError(f"--images {folder}: no .png, .jpg or .jpeg images in it "
                                 "(subfolders are not searched)")
    return dict(sorted(paths.items()))


def _class_names(text: str) -> list[str]:
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in VEHICLE_CLASSES]
    if unknown or not names:
        problem = f"unknown class {', '.join(unknown)}" if unknown else "no class given"
        raise MasksArgumentError(f"--classes {text!r}: {problem}; choose from "
                                 f"{','.join(VEHICLE_CLASSES)} (the paper's foreground)")
    return names


def _check_settings(args: argparse.Namespace) -> None:
    for option, value in (("--score-threshold", args.score_threshold),
                          ("--mask-threshold", args.mask_threshold)):
        if not 0.0 <= value <= 1.0:
            raise MasksArgumentError(f"{option} must lie in [0, 1], got {value}")
    if args.batch_size < 1:
        raise MasksArgumentError(f"--batch-size must be at least 1, got {args.batch_size}")


def _build(build, *args, **kwargs):
    """build(...), with a detector that does not fit its weights file as a one-line error."""
    try:
        return build(*args, **kwargs)
    except ValueError as error:  # weights of another arch or class count
        # The first line names the file; torch's list of every mismatching tensor follows.
        summary = str(error).splitlines()[0].rstrip(":")
        raise MasksArgumentError(f"--weights: {summary}; --arch must name the architecture "
                                 f"the weights are of ({', '.join(ARCHS)})") from None


def load_mask_detector(weights: str, arch: str | None, image_shape, score_threshold: float):
    """(detector, arch, number of classes, weights file) for --weights / --arch, built to
    detect at `image_shape`'s size and to keep boxes down to `score_threshold`."""
    height, width = image_shape[:2]
    options = {"min_size": min(height, width), "max_size": max(height, width),
               "box_score_thresh": score_threshold}
    if weights == "coco":
        arch = arch or DEFAULT_ARCH
        if arch not in COCO_WEIGHTS:
            raise MasksArgumentError(f"--weights coco: torchvision has COCO weights for "
                                     f"{', '.join(sorted(COCO_WEIGHTS))}, not for --arch {arch}")
        detector = _build(build_detector, arch, COCO_NUM_CLASSES, "coco", **options)
        return detector, arch, COCO_NUM_CLASSES, coco_weights_path(arch)

    path = Path(weights)
    checkpoint = read_checkpoint_file(
        path, "give coco, the detector stage's models/detector/model.pt or a torchvision "
              "Mask R-CNN state_dict")
    if isinstance(checkpoint, dict) and "build_options" in checkpoint:  # save_detector's
        saved = checkpoint["build_options"]
        if arch is not None and arch != saved["arch"]:
            raise MasksArgumentError(f"--weights {path} is a {saved['arch']} detector, not "
                                     f"--arch {arch}: leave --arch out")
        detector = _build(load_detector, path, **options)
        return detector, saved["arch"], int(saved["num_classes"]), path

    state = checkpoint.get("state_dict", checkpoint) if isinstance(checkpoint, dict) else None
    if not isinstance(state, dict) or CLASS_COUNT_KEY not in state:
        raise MasksArgumentError(f"--weights {path}: neither a detector stage checkpoint "
                                 f"(save_detector) nor a Mask R-CNN state_dict (no "
                                 f"{CLASS_COUNT_KEY})")
    arch = arch or DEFAULT_ARCH
    num_classes = int(state[CLASS_COUNT_KEY].shape[0])
    detector = _build(build_detector, arch, num_classes, path, **options)
    return detector, arch, num_classes, path


def check_replaceable(out: Path, settings: dict, ids, overwrite: bool) -> None:
    """Refuse (MasksArgumentError) an --out whose file writing the cache would destroy (see
    cache_replacement_problem), unless --overwrite."""
    problem = cache_replacement_problem(out, settings, ids)
    if problem is not None and not overwrite:
        raise MasksArgumentError(f"--out {out}: {problem}; pass --overwrite to replace it, or "
                                 "choose another --out")


def run(args: argparse.Namespace) -> int:
    classes = _class_names(args.classes)
    _check_settings(args)
    check_output_file(args.out)
    image_paths = image_paths_in(args.images)
    try:
        device = resolve_device(args.device)
    except RuntimeError as error:  # --device cuda without a GPU
        raise MasksArgumentError(f"--device: {error}") from None

    first_image = read_image(next(iter(image_paths.values())))
    detector, arch, num_classes, weights_file = load_mask_detector(
        args.weights, args.arch, first_image.shape, args.score_threshold)
    try:
        label_space = label_space_of(num_classes)
    except ValueError as error:
        raise MasksArgumentError(f"--weights {weights_file}: {error}") from None
    detectable = set(vehicle_label_map(label_space).values())
    undetectable = [name for name in classes if name not in detectable]
    if undetectable:
        print(f"lrstereo masks: note: the {label_space} detector has no class for "
              f"{', '.join(undetectable)}: nothing is masked for "
              f"{'it' if len(undetectable) == 1 else 'them'}", file=sys.stderr)

    attrs = cache_attrs(arch, weights_fingerprint(weights_file), args.score_threshold,
                        args.mask_threshold, classes, label_space)
    labels = foreground_labels(classes, label_space)
    precision = resolve_precision(args.precision, device)
    check_replaceable(args.out, mask_cache_settings(attrs, args.score_threshold,
                                                    args.mask_threshold, labels, precision),
                      image_paths, args.overwrite)
    out = write_mask_cache(
        detector, image_paths, args.out, attrs, batch_size=args.batch_size, device=device,
        score_threshold=args.score_threshold, mask_threshold=args.mask_threshold,
        foreground_labels=labels, progress=not args.quiet, precision=precision)

    with MaskStore(out) as store:
        instances = sum(len(store.instances(image_id)["labels"]) for image_id in store.ids)
        print(f"wrote the vehicle masks of {len(store)} images ({instances} instances) to {out}")
    return 0
