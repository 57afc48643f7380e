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

import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from pipeline.datasets.kitti import KITTI2015_LAYOUT
from pipeline.engine.prediction_inputs import (
    PairCalibration,
    StereoPairFiles,
    listed_names,
    read_kitti_calibration,
    read_pair,
    require_unique_names,
)
from pipeline.engine.prediction_outputs import (
    DEFAULT_METHOD_NAME,
    DEFAULT_OUTPUT_FORMATS,
    DEFAULT_POINT_CLOUD_MAX_DEPTH,
    FORMATS_NEEDING_CALIBRATION,
    FORMATS_USING_CALIBRATION,
    OUTPUT_FORMATS,
    PredictionArgumentError,
    check_depth_arguments,
    check_output_folder,
    pair_output_paths,
    pair_writers,
    write_all_or_nothing,
    write_prediction,
)
from pipeline.engine.training_checkpoint import read_model_config
from pipeline.engine.training_config import ModelConfig, build_model
from pipeline.models import CheckpointError, load_psmnet_checkpoint
from pipeline.models.inference import predict_disparity
from pipeline.runtime import resolve_device, resolve_precision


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



def predict_files(checkpoint, left_path, right_path, out_dir, focal: float | None = None,
                  baseline: float | None = None, cx: float | None = None, cy: float | None = None,
                  device: str = "auto", max_depth: float = DEFAULT_POINT_CLOUD_MAX_DEPTH,
                  precision: str = "fp32") -> dict[str, Path]:
    """Load model.pt, predict the pair of image files, write the outputs; returns {name: path}.

    Every argument is checked before inference (the calibration and output folder even before
    the model is loaded); a bad one raises a UserError naming it (PredictionArgumentError,
    DataFormatError for an image, CheckpointError) and writes nothing.
    """
    check_depth_arguments(focal, baseline, cx, cy, max_depth)
    check_output_folder(out_dir, with_depth=focal is not None)
    torch_device = resolve_device(device)
    precision = resolve_precision(precision, torch_device)
    left_rgb, right_rgb = read_pair(left_path, right_path)
    model, _ = load_model(checkpoint, torch_device)
    disparity = predict_disparity(model, left_rgb, right_rgb, torch_device, precision)
    return write_prediction(out_dir, left_rgb, disparity, focal, baseline, cx, cy, max_depth)



@dataclass
class BatchResult:
    """What `predict_pairs` did: the names predicted and skipped, and the seconds each
    predicted pair took, all of it (reading, model, writing) and the model alone."""

    predicted: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    model_seconds: list[float] = field(default_factory=list)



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
            f"{listed_names(uncalibrated)}: give --focal (px) and --baseline (m), or a --kitti-root "
            f"with {KITTI2015_LAYOUT.calib_dir}/"
        )
    return calibrations



def predict_pairs(checkpoint, pairs: Sequence[StereoPairFiles], out_dir,
                  formats: Sequence[str] = DEFAULT_OUTPUT_FORMATS,
                  calibration: PairCalibration | None = None, device: str = "auto",
                  max_depth: float = DEFAULT_POINT_CLOUD_MAX_DEPTH,
                  method_name: str = DEFAULT_METHOD_NAME, overwrite: bool = False,
                  progress: bool = True, precision: str = "fp32") -> BatchResult:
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
    require_unique_names(list(pairs), "the pairs")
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
    precision = resolve_precision(precision, torch_device)
    model, _ = load_model(checkpoint, torch_device)
    for pair, known, paths in tqdm(todo, desc="predict", unit="pair", disable=not progress):
        started = time.perf_counter()
        left_rgb, right_rgb = read_pair(pair.left, pair.right)
        model_started = time.perf_counter()
        # one pair at a time through the padded full-image path: any size, sizes may differ
        disparity = predict_disparity(model, left_rgb, right_rgb, torch_device,
                                      precision)  # waits for it
        model_seconds = time.perf_counter() - model_started
        for path in paths.values():
            path.parent.mkdir(parents=True, exist_ok=True)
        write_all_or_nothing(pair_writers(paths, left_rgb, disparity, known, max_depth,
                                            model_seconds))
        result.predicted.append(pair.name)
        result.model_seconds.append(model_seconds)
        result.seconds.append(time.perf_counter() - started)
    return result
