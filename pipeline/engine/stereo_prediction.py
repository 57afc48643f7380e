"""Prediction for one stereo pair or many: disparity, and with a calibration depth and a point
cloud.

One pair (`predict_files`) writes these files into the output folder:

- disparity.png        KITTI format: uint16, disparity (px) * 256 (pipeline.io)
- disparity_color.png  KITTI colour scale (pipeline.viz)
and when the focal length f (px) and baseline B (m) are given:
- depth.npy            float32 H x W depth in metres, Z = f * B / d; 0 where d <= MIN_DISPARITY
- depth.png            uint16 H x W, depth (m) * 256 as the KITTI depth benchmark stores it;
                       0 = no depth, and depths beyond 255.99 m (which uint16 cannot hold) are 0
- depth_color.png      colour depth, red = near to blue = max_depth
- points.ply           binary PLY of the pixels with depth <= max_depth, in the left camera
                       frame (x right, y down, z forward, metres), coloured by the left image;
                       principal point (cx, cy) defaults to the image centre

Every argument is checked before the model is loaded, and the outputs are written as one set:
each to a temporary file in the output folder, renamed into place only once all are written, so
a failure never leaves part of a new output set.

Many pairs (`predict_pairs`; pairs found by `pairs_from_folders`, `pairs_from_patterns` or
`pairs_from_kitti_root`) are predicted one at a time, so pairs of different sizes mix freely,
and written in the formats asked for, each pair's outputs named by the pair's name:
- kitti       disp_0/<name>.png: uint16 disparity * 256 at the input's size (KITTI 2015
              submission; a KITTI root's names are its image ids NNNNNN_10)
- middlebury  middlebury/<name>/disp0<METHOD>.pfm (float32 disparity, PFM rows bottom-up) and
              middlebury/<name>/time<METHOD>.txt (the model's seconds for the pair, the number
              only): Middlebury v3's upload layout, used by the Robust Vision Challenge
- depth       depth/<name>.npy (float32 m) and depth/<name>.png (uint16 m * 256), as above
- color       color/<name>_disparity.png, and with a calibration color/<name>_depth.png
- ply         ply/<name>.ply, the point cloud as above
depth and ply need a calibration: --focal/--baseline for every pair, or a KITTI root's
calib_cam_to_cam/NNNNNN.txt per pair (f, B and the principal point from P_rect_02/P_rect_03).
Each pair's outputs are written all or none as above, so a pair whose outputs all exist is
finished: a rerun after an interruption skips it and goes on with the rest.
"""

from __future__ import annotations

import glob
import math
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from pipeline.datasets.kitti import GROUND_TRUTH_FRAME_SUFFIX, KITTI2015_LAYOUT
from pipeline.engine.model_evaluation import PREDICTIONS_FOLDER
from pipeline.engine.training_checkpoint import read_model_config
from pipeline.engine.training_config import ModelConfig, build_model
from pipeline.errors import UserError
from pipeline.geometry import MIN_DISPARITY, depth_from_disparity
from pipeline.io import (
    CALIB_KEYS,
    KITTI_DISPARITY_SCALE,
    DataFormatError,
    read_calib_matrices,
    read_calibration,
    read_image,
    write_disparity_png,
    write_image,
    write_pfm,
)
from pipeline.models import CheckpointError, load_psmnet_checkpoint
from pipeline.models.inference import predict_disparity
from pipeline.runtime import resolve_device
from pipeline.viz import colorize_depth, colorize_disparity, points_from_depth, write_ply

# KITTI's depth benchmark stores depth PNGs as uint16 metres * 256, like its disparity PNGs.
DEPTH_PNG_SCALE = KITTI_DISPARITY_SCALE
DEFAULT_POINT_CLOUD_MAX_DEPTH = 80.0  # m: the paper's evaluation range


class PredictionArgumentError(UserError, ValueError):
    """An argument of a prediction (calibration, depth range, output folder) cannot be used,
    or its output folder cannot take the files."""


def load_model(checkpoint, device: torch.device | str = "cpu") -> tuple[torch.nn.Module, ModelConfig]:
    """The model saved in a model.pt by the trainer, rebuilt from its model_config, in eval mode.

    Raises CheckpointError naming the file when it is not such a model.pt or does not fit the
    settings it stores.
    """
    stored = read_model_config(checkpoint)
    unknown = sorted(set(stored) - set(ModelConfig.__dataclass_fields__))
    if unknown:
        raise CheckpointError(checkpoint, f"model_config holds settings this version does not "
                                          f"know ({', '.join(unknown)}): it was written by "
                                          "another version of the project")
    model_config = ModelConfig(**stored)
    try:
        model = build_model(model_config)
    except ValueError as error:  # e.g. a width of 0 in an edited file
        raise CheckpointError(checkpoint, f"model_config cannot be built: {error}") from None
    load_psmnet_checkpoint(checkpoint, model, strict=True)
    return model.to(device).eval(), model_config


def _require_positive_finite(value: float, what: str) -> None:
    if not (math.isfinite(value) and value > 0):
        raise PredictionArgumentError(f"{what} must be a positive, finite number, got {value}")


def check_depth_arguments(focal: float | None, baseline: float | None, cx: float | None,
                          cy: float | None, max_depth: float) -> None:
    """Raise PredictionArgumentError naming the argument (and its lrstereo flag) that is unusable."""
    if (focal is None) != (baseline is None):
        raise PredictionArgumentError("give both the focal length (--focal, px) and the baseline "
                                      "(--baseline, m) for depth, or neither")
    if focal is not None:
        _require_positive_finite(focal, "the focal length (--focal, px)")
        _require_positive_finite(baseline, "the baseline (--baseline, m)")
    for value, what in ((cx, "the principal point x (--cx, px)"),
                        (cy, "the principal point y (--cy, px)")):
        if value is not None and not math.isfinite(value):
            raise PredictionArgumentError(f"{what} must be a finite number, got {value}")
    _require_positive_finite(max_depth, "the farthest depth (--max-depth, m)")


def output_paths(out_dir, with_depth: bool) -> dict[str, Path]:
    """{name: path} of the files a prediction writes into out_dir (the module docstring's list)."""
    out_dir = Path(out_dir)
    names = {"disparity": "disparity.png", "disparity_color": "disparity_color.png"}
    if with_depth:
        names.update({"depth_npy": "depth.npy", "depth_png": "depth.png",
                      "depth_color": "depth_color.png", "points": "points.ply"})
    return {name: out_dir / file_name for name, file_name in names.items()}


def check_output_folder(out_dir, with_depth: bool) -> None:
    """Raise PredictionArgumentError when out_dir, or a file it is to receive, is not writable
    as such: a file where the folder should be, or a folder where an output file should be."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise PredictionArgumentError(f"--out {out_dir} is a file, not a folder")
    for path in output_paths(out_dir, with_depth).values():
        if path.is_dir():
            raise PredictionArgumentError(f"{path} is a folder: remove it, or choose another --out")


def _write_all_or_nothing(writers: dict[Path, Callable[[Path], None]]) -> None:
    """Write each file through `writers[path](temporary path)` in the path's folder, then rename
    all of them into place; when any write fails, none of the new files is left behind.

    The temporary name keeps the suffix: cv2.imwrite picks the format by it and np.save would
    append ".npy" otherwise.
    """
    temporaries = {path: path.with_name(f".{path.stem}.partial-{os.getpid()}{path.suffix}")
                   for path in writers}
    try:
        for path, write in writers.items():
            try:
                write(temporaries[path])
            except (OSError, DataFormatError) as error:  # e.g. a full disk (cv2 says only False)
                reason = getattr(error, "strerror", None) or "the file could not be created"
                raise PredictionArgumentError(
                    f"{path}: could not be written ({reason}); no output of this prediction "
                    "was written"
                ) from None
        for path, temporary in temporaries.items():
            os.replace(temporary, path)
    finally:
        for temporary in temporaries.values():
            if temporary.is_file():  # only what a write left: not a folder someone put there
                temporary.unlink()


def read_pair(left_path, right_path) -> tuple[np.ndarray, np.ndarray]:
    """The left and right RGB images; DataFormatError naming the right one when sizes differ."""
    left_rgb, right_rgb = read_image(left_path), read_image(right_path)
    if left_rgb.shape != right_rgb.shape:
        raise DataFormatError(
            right_path, f"right image is {right_rgb.shape[1]}x{right_rgb.shape[0]} but the left "
            f"image {left_path} is {left_rgb.shape[1]}x{left_rgb.shape[0]}: give a rectified pair "
            "of one size"
        )
    return left_rgb, right_rgb


def depth_map(disparity: np.ndarray, focal: float, baseline: float) -> np.ndarray:
    """Z = f * B / d (m) as float32; 0 where the disparity is not above MIN_DISPARITY."""
    disparity = np.asarray(disparity, dtype=np.float64)
    has_depth = np.isfinite(disparity) & (disparity > MIN_DISPARITY)
    depth = np.where(has_depth, depth_from_disparity(disparity, focal, baseline), 0.0)
    return depth.astype(np.float32)


def write_depth_png(path, depth: np.ndarray) -> None:
    """uint16 depth * 256 (KITTI depth format); 0 for no depth or beyond the uint16 range."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    raw = np.round(np.asarray(depth, dtype=np.float64) * DEPTH_PNG_SCALE)
    raw = np.where((raw > 0) & (raw <= np.iinfo(np.uint16).max), raw, 0).astype(np.uint16)
    if not cv2.imwrite(str(path), raw):
        raise DataFormatError(path, "could not write depth PNG")


def write_prediction(out_dir, left_rgb: np.ndarray, disparity: np.ndarray,
                     focal: float | None = None, baseline: float | None = None,
                     cx: float | None = None, cy: float | None = None,
                     max_depth: float = DEFAULT_POINT_CLOUD_MAX_DEPTH) -> dict[str, Path]:
    """Write the outputs listed in the module docstring, all or none; returns {name: path}."""
    check_depth_arguments(focal, baseline, cx, cy, max_depth)
    with_depth = focal is not None
    check_output_folder(out_dir, with_depth)
    paths = output_paths(out_dir, with_depth)
    writers = {
        paths["disparity"]: lambda path: write_disparity_png(path, disparity),
        paths["disparity_color"]: lambda path: write_image(path, colorize_disparity(disparity)),
    }
    if with_depth:
        height, width = disparity.shape
        cx = (width - 1) / 2.0 if cx is None else cx
        cy = (height - 1) / 2.0 if cy is None else cy
        depth = depth_map(disparity, focal, baseline)
        points, colors = points_from_depth(depth, left_rgb, focal, cx, cy, max_depth)
        writers.update({
            paths["depth_npy"]: lambda path: np.save(path, depth),
            paths["depth_png"]: lambda path: write_depth_png(path, depth),
            paths["depth_color"]: lambda path: write_image(path, colorize_depth(depth, max_depth)),
            paths["points"]: lambda path: write_ply(path, points, colors),
        })
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    _write_all_or_nothing(writers)
    return paths


def predict_files(checkpoint, left_path, right_path, out_dir, focal: float | None = None,
                  baseline: float | None = None, cx: float | None = None, cy: float | None = None,
                  device: str = "auto",
                  max_depth: float = DEFAULT_POINT_CLOUD_MAX_DEPTH) -> dict[str, Path]:
    """Load model.pt, predict the pair of image files, write the outputs; returns {name: path}.

    Every argument is checked before inference (the calibration and output folder even before
    the model is loaded); a bad one raises a UserError naming it (PredictionArgumentError,
    DataFormatError for an image, CheckpointError) and writes nothing.
    """
    check_depth_arguments(focal, baseline, cx, cy, max_depth)
    check_output_folder(out_dir, with_depth=focal is not None)
    torch_device = resolve_device(device)
    left_rgb, right_rgb = read_pair(left_path, right_path)
    model, _ = load_model(checkpoint, torch_device)
    disparity = predict_disparity(model, left_rgb, right_rgb, torch_device)
    return write_prediction(out_dir, left_rgb, disparity, focal, baseline, cx, cy, max_depth)


# --- many pairs -----------------------------------------------------------------------------

OUTPUT_FORMATS = ("kitti", "middlebury", "depth", "color", "ply")
DEFAULT_OUTPUT_FORMATS = ("kitti",)
FORMATS_NEEDING_CALIBRATION = ("depth", "ply")
FORMATS_USING_CALIBRATION = ("depth", "color", "ply")  # color adds the depth colour map
MIDDLEBURY_FOLDER = "middlebury"
DEFAULT_METHOD_NAME = "LRPSMNet"  # the XXX of Middlebury's disp0XXX.pfm and timeXXX.txt
# Files OpenCV reads that a folder of stereo images is likely to hold.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif", ".tiff", ".webp")
_MAX_NAMES_IN_ERROR = 3


class PredictionInputError(UserError, ValueError):
    """The pairs to predict cannot be found or matched (--left/--right, --left-dir/--right-dir,
    --kitti-root)."""


@dataclass(frozen=True)
class PairCalibration:
    """Focal length (px), baseline (m) and principal point (px; None = the image centre)."""

    focal: float
    baseline: float
    cx: float | None = None
    cy: float | None = None


@dataclass(frozen=True)
class StereoPairFiles:
    """One pair to predict; `name` names its outputs, `calibration_file` is a KITTI
    calib_cam_to_cam file (read only when a format uses the calibration)."""

    name: str
    left: Path
    right: Path
    calibration_file: Path | None = None


@dataclass
class BatchResult:
    """What `predict_pairs` did: the names predicted and skipped, and the seconds each
    predicted pair took, all of it (reading, model, writing) and the model alone."""

    predicted: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    model_seconds: list[float] = field(default_factory=list)


def _listed(names: Sequence) -> str:
    shown = ", ".join(str(name) for name in names[:_MAX_NAMES_IN_ERROR])
    extra = len(names) - _MAX_NAMES_IN_ERROR
    return shown + (f" and {extra} more" if extra > 0 else "")


def _images_in(folder: Path, flag: str) -> dict[str, Path]:
    """{file name: path} of the images in `folder` (not its subfolders, not hidden files)."""
    if not folder.is_dir():
        what = "is a file, not a folder" if folder.exists() else "folder not found"
        raise PredictionInputError(f"{flag} {folder}: {what}")
    images = {path.name: path for path in folder.iterdir()
              if path.is_file() and not path.name.startswith(".")
              and path.suffix.lower() in IMAGE_SUFFIXES}
    if not images:
        raise PredictionInputError(f"{flag} {folder} holds no images "
                                   f"({', '.join(IMAGE_SUFFIXES)}): give the folder of the images")
    return images


def _require_unique_names(pairs: list[StereoPairFiles], source: str) -> list[StereoPairFiles]:
    seen: dict[str, Path] = {}
    for pair in pairs:
        if pair.name in seen:
            raise PredictionInputError(
                f"{source}: {seen[pair.name]} and {pair.left} would write outputs of one name "
                f"'{pair.name}': give each left image its own file name"
            )
        seen[pair.name] = pair.left
    return pairs


def pairs_from_folders(left_dir, right_dir) -> list[StereoPairFiles]:
    """The pairs of two folders, matched by file name (a.png with a.png), in name order;
    each pair is named by the file's stem. Every image must have its partner."""
    left_dir, right_dir = Path(left_dir), Path(right_dir)
    left_images = _images_in(left_dir, "--left-dir")
    right_images = _images_in(right_dir, "--right-dir")
    sides = (("--left-dir", left_dir, left_images), ("--right-dir", right_dir, right_images))
    for (flag, folder, images), (other_flag, other_folder, other_images) in (sides,
                                                                           sides[::-1]):
        unmatched = sorted(set(images) - set(other_images))
        if unmatched:
            raise PredictionInputError(
                f"{other_flag} {other_folder} has no image named like {_listed(unmatched)} of "
                f"{flag} {folder}: pairs are matched by file name, so both folders need the "
                "same names"
            )
    pairs = [StereoPairFiles(Path(name).stem, left_images[name], right_images[name])
             for name in sorted(left_images)]
    return _require_unique_names(pairs, f"--left-dir {left_dir}")


def _has_glob_pattern(text: str) -> bool:
    return any(character in text for character in "*?[")


def is_single_pair(left: Sequence[str], right: Sequence[str]) -> bool:
    """True when --left and --right each name one file (no glob pattern): today's one-pair form."""
    return (len(left) == 1 and len(right) == 1
            and not _has_glob_pattern(str(left[0])) and not _has_glob_pattern(str(right[0])))


def _expand(patterns: Sequence[str], flag: str) -> list[Path]:
    """The files of file names and glob patterns (quoted, or already expanded by the shell)."""
    files = []
    for pattern in map(str, patterns):
        if _has_glob_pattern(pattern):
            matches = [Path(match) for match in glob.glob(pattern) if Path(match).is_file()]
            if not matches:
                raise PredictionInputError(f"{flag} '{pattern}' matches no file")
            files.extend(matches)
        elif Path(pattern).is_dir():
            raise PredictionInputError(f"{flag} {pattern} is a folder: give folders of pairs as "
                                       "--left-dir/--right-dir, or a glob such as 'DIR/*.png'")
        elif not Path(pattern).is_file():
            raise PredictionInputError(f"{flag} {pattern}: file not found")
        else:
            files.append(Path(pattern))
    return sorted(files, key=str)


def pairs_from_patterns(left: Sequence[str], right: Sequence[str]) -> list[StereoPairFiles]:
    """Pairs from files or glob patterns, matched in sorted path order (the k-th left file with
    the k-th right one), which also pairs Middlebury's and ETH3D's <scene>/im0.png with
    <scene>/im1.png. A pair is named by its left file's stem; when stems repeat (im0 in every
    scene folder), by the left file's folder name."""
    left_files, right_files = _expand(left, "--left"), _expand(right, "--right")
    if len(left_files) != len(right_files):
        raise PredictionInputError(
            f"--left {' '.join(map(str, left))} matches {len(left_files)} files but --right "
            f"{' '.join(map(str, right))} matches {len(right_files)}: pairs are matched in "
            "sorted order, so both sides must match as many files"
        )
    stems = [path.stem for path in left_files]
    folder_names = [path.parent.name for path in left_files]
    names = stems if len(set(stems)) == len(stems) else folder_names
    pairs = [StereoPairFiles(name, left_path, right_path)
             for name, left_path, right_path in zip(names, left_files, right_files)]
    return _require_unique_names(pairs, "--left")


def pairs_from_kitti_root(root) -> list[StereoPairFiles]:
    """The `_10` frames of a KITTI 2015 training/ or testing/ folder (image_2/ left, image_3/
    right), named by image id NNNNNN_10, with calib_cam_to_cam/NNNNNN.txt when that folder is
    there."""
    root = Path(root)
    layout = KITTI2015_LAYOUT
    if not root.is_dir():
        raise PredictionInputError(f"--kitti-root {root}: folder not found (give the KITTI 2015 "
                                   f"training/ or testing/ folder, the one holding "
                                   f"{layout.left_dir}/)")
    left_dir, right_dir = root / layout.left_dir, root / layout.right_dir
    for folder, what in ((left_dir, "left"), (right_dir, "right")):
        if not folder.is_dir():
            raise PredictionInputError(f"--kitti-root {root} has no {folder.name}/ folder of "
                                       f"{what} images: give the folder holding "
                                       f"{layout.left_dir}/ and {layout.right_dir}/")
    ids = sorted(path.stem for path in left_dir.glob(f"*{GROUND_TRUTH_FRAME_SUFFIX}.png"))
    if not ids:
        raise PredictionInputError(f"--kitti-root {root}: {left_dir} holds no "
                                   f"NNNNNN{GROUND_TRUTH_FRAME_SUFFIX}.png frames")
    missing = [image_id for image_id in ids if not (right_dir / f"{image_id}.png").is_file()]
    if missing:
        raise PredictionInputError(f"--kitti-root {root}: {right_dir} lacks the right images "
                                   f"of {_listed(missing)}")
    calib_dir = root / layout.calib_dir
    has_calibration = calib_dir.is_dir()
    return [StereoPairFiles(
        image_id, left_dir / f"{image_id}.png", right_dir / f"{image_id}.png",
        # the calibration file is named by the frame number, without the _10
        calib_dir / f"{image_id.removesuffix(GROUND_TRUTH_FRAME_SUFFIX)}.txt"
        if has_calibration else None,
    ) for image_id in ids]


def read_kitti_calibration(path) -> PairCalibration:
    """f, B and the principal point of a KITTI 2015 calib_cam_to_cam file (P_rect_02/03)."""
    left_key, right_key = CALIB_KEYS["kitti2015"]
    stereo = read_calibration(path, left_key, right_key)  # checks both matrices, f and B
    left_projection = read_calib_matrices(path)[left_key].reshape(3, 4)
    return PairCalibration(stereo.focal, stereo.baseline,
                           cx=float(left_projection[0, 2]), cy=float(left_projection[1, 2]))


def pair_output_paths(out_dir, name: str, formats: Sequence[str], with_depth: bool,
                      method_name: str = DEFAULT_METHOD_NAME) -> dict[str, Path]:
    """{output: path} of one pair's files in the formats asked for (the module docstring)."""
    out_dir = Path(out_dir)
    paths = {}
    if "kitti" in formats:
        paths["kitti"] = out_dir / PREDICTIONS_FOLDER / f"{name}.png"
    if "middlebury" in formats:
        scene_dir = out_dir / MIDDLEBURY_FOLDER / name  # Middlebury: one folder per scene
        paths["middlebury_disparity"] = scene_dir / f"disp0{method_name}.pfm"
        paths["middlebury_time"] = scene_dir / f"time{method_name}.txt"
    if "depth" in formats:
        paths["depth_npy"] = out_dir / "depth" / f"{name}.npy"
        paths["depth_png"] = out_dir / "depth" / f"{name}.png"
    if "color" in formats:
        paths["disparity_color"] = out_dir / "color" / f"{name}_disparity.png"
        if with_depth:
            paths["depth_color"] = out_dir / "color" / f"{name}_depth.png"
    if "ply" in formats:
        paths["points"] = out_dir / "ply" / f"{name}.ply"
    return paths


def _check_batch_arguments(out_dir: Path, formats: Sequence[str], method_name: str,
                           calibration: PairCalibration | None, max_depth: float) -> None:
    if not formats:
        raise PredictionArgumentError("--format needs at least one of " + ", ".join(OUTPUT_FORMATS))
    unknown = sorted(set(formats) - set(OUTPUT_FORMATS))
    if unknown:
        raise PredictionArgumentError(f"--format {', '.join(unknown)} is not one of "
                                      f"{', '.join(OUTPUT_FORMATS)}")
    if not re.fullmatch(r"[A-Za-z0-9_-]+", method_name):
        raise PredictionArgumentError(f"--method-name '{method_name}' must be letters, digits, "
                                      "'_' or '-' (it becomes part of file names)")
    if calibration is None:
        check_depth_arguments(None, None, None, None, max_depth)
    else:
        check_depth_arguments(calibration.focal, calibration.baseline, calibration.cx,
                              calibration.cy, max_depth)
    if out_dir.exists() and not out_dir.is_dir():
        raise PredictionArgumentError(f"--out {out_dir} is a file, not a folder")


def _calibrations(pairs: Sequence[StereoPairFiles], formats: Sequence[str],
                  calibration: PairCalibration | None) -> list[PairCalibration | None]:
    """Each pair's calibration (the flags' for all, or its KITTI file), None where no format
    uses one; raises naming the flags when a format needs one that is missing."""
    with_files = [pair for pair in pairs if pair.calibration_file is not None]
    if calibration is not None and with_files:
        raise PredictionArgumentError(
            f"the --kitti-root's {with_files[0].calibration_file.parent} holds each pair's "
            "calibration: drop --focal/--baseline/--cx/--cy, or give the image folders as "
            "--left-dir/--right-dir"
        )
    if not set(formats) & set(FORMATS_USING_CALIBRATION):
        return [None] * len(pairs)
    calibrations = [calibration if pair.calibration_file is None
                    else read_kitti_calibration(pair.calibration_file) for pair in pairs]
    needing = sorted(set(formats) & set(FORMATS_NEEDING_CALIBRATION))
    uncalibrated = [pair.name for pair, known in zip(pairs, calibrations) if known is None]
    if needing and uncalibrated:
        raise PredictionArgumentError(
            f"--format {' '.join(needing)} needs a calibration, and none is known for "
            f"{_listed(uncalibrated)}: give --focal (px) and --baseline (m), or a --kitti-root "
            f"with {KITTI2015_LAYOUT.calib_dir}/"
        )
    return calibrations


def _pair_writers(paths: dict[str, Path], left_rgb: np.ndarray, disparity: np.ndarray,
                  calibration: PairCalibration | None, max_depth: float,
                  model_seconds: float) -> dict[Path, Callable[[Path], None]]:
    """{path: write(temporary path)} for one pair's outputs."""
    writers = {}
    if "kitti" in paths:
        writers[paths["kitti"]] = lambda path: write_disparity_png(path, disparity)
    if "middlebury_disparity" in paths:
        writers[paths["middlebury_disparity"]] = lambda path: write_pfm(path, disparity)
        # Middlebury: "the file must contain only that number"
        writers[paths["middlebury_time"]] = lambda path: path.write_text(f"{model_seconds:.6f}")
    if "disparity_color" in paths:
        writers[paths["disparity_color"]] = (
            lambda path: write_image(path, colorize_disparity(disparity)))
    if calibration is not None:
        height, width = disparity.shape
        cx = (width - 1) / 2.0 if calibration.cx is None else calibration.cx
        cy = (height - 1) / 2.0 if calibration.cy is None else calibration.cy
        depth = depth_map(disparity, calibration.focal, calibration.baseline)
        if "depth_npy" in paths:
            writers[paths["depth_npy"]] = lambda path: np.save(path, depth)
            writers[paths["depth_png"]] = lambda path: write_depth_png(path, depth)
        if "depth_color" in paths:
            writers[paths["depth_color"]] = (
                lambda path: write_image(path, colorize_depth(depth, max_depth)))
        if "points" in paths:
            points, colors = points_from_depth(depth, left_rgb, calibration.focal, cx, cy,
                                               max_depth)
            writers[paths["points"]] = lambda path: write_ply(path, points, colors)
    return writers


def predict_pairs(checkpoint, pairs: Sequence[StereoPairFiles], out_dir,
                  formats: Sequence[str] = DEFAULT_OUTPUT_FORMATS,
                  calibration: PairCalibration | None = None, device: str = "auto",
                  max_depth: float = DEFAULT_POINT_CLOUD_MAX_DEPTH,
                  method_name: str = DEFAULT_METHOD_NAME, overwrite: bool = False,
                  progress: bool = True) -> BatchResult:
    """Predict each pair one at a time and write its outputs in `formats` (all or none per
    pair); a pair whose outputs all exist is skipped unless `overwrite`.

    `calibration` (the --focal/--baseline flags) applies to every pair; pairs with a KITTI
    calibration file use theirs. The arguments, calibration files and output paths are checked
    before the model is loaded. An image that cannot be read, or a pair of two sizes, stops the
    run with a DataFormatError naming the file; the pairs written before it stay, so a rerun
    goes on from there.
    """
    out_dir = Path(out_dir)
    _check_batch_arguments(out_dir, formats, method_name, calibration, max_depth)
    _require_unique_names(list(pairs), "the pairs")
    calibrations = _calibrations(pairs, formats, calibration)
    all_paths = [pair_output_paths(out_dir, pair.name, formats, known is not None, method_name)
                 for pair, known in zip(pairs, calibrations)]
    for paths in all_paths:
        for path in paths.values():
            if path.is_dir():
                raise PredictionArgumentError(f"{path} is a folder: remove it, or choose "
                                              "another --out")

    result = BatchResult()
    todo = []
    for pair, known, paths in zip(pairs, calibrations, all_paths):
        if not overwrite and all(path.is_file() for path in paths.values()):
            result.skipped.append(pair.name)
        else:
            todo.append((pair, known, paths))
    if not todo:
        return result

    torch_device = resolve_device(device)
    model, _ = load_model(checkpoint, torch_device)
    for pair, known, paths in tqdm(todo, desc="predict", unit="pair", disable=not progress):
        started = time.perf_counter()
        left_rgb, right_rgb = read_pair(pair.left, pair.right)
        model_started = time.perf_counter()
        # one pair at a time through the padded full-image path: any size, sizes may differ
        disparity = predict_disparity(model, left_rgb, right_rgb, torch_device)  # waits for it
        model_seconds = time.perf_counter() - model_started
        for path in paths.values():
            path.parent.mkdir(parents=True, exist_ok=True)
        _write_all_or_nothing(_pair_writers(paths, left_rgb, disparity, known, max_depth,
                                            model_seconds))
        result.predicted.append(pair.name)
        result.model_seconds.append(model_seconds)
        result.seconds.append(time.perf_counter() - started)
    return result
