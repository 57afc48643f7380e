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

The work is done by two objects, the Python API (`pipeline.stereo` gives them to users) and
`lrstereo predict` alike: `StereoModel` (a loaded network with its settings, device and
precision; `StereoModel.load`, `predict`) and `StereoPrediction` (one pair's disparity, and with
a calibration its depth, colour maps, point cloud; `save` writes the files above).
`StereoModel.load` takes a model.pt written by the trainer, which records its model settings
(any setting also given must agree), or a checkpoint without them, such as the original PSMNet
release's .tar, with the settings given (`MODEL_SETTING_FLAGS`; at least
`REQUIRED_MODEL_SETTINGS`, the rest default to the original's): the loading and its settings
are pipeline.engine.model_loading's (`load_model`).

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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from pipeline.datasets.kitti import KITTI2015_LAYOUT
from pipeline.engine.model_loading import (
    MODEL_SETTING_FLAGS,
    ORIGINAL_PSMNET,  # noqa: F401 (still importable from here, where it was defined before)
    ModelSettingsError,  # noqa: F401 (as ORIGINAL_PSMNET)
    checked_model_settings,
    load_model,
)
from pipeline.engine.prediction_inputs import (
    PairCalibration,
    PredictionInputError,
    StereoPairFiles,
    check_pair_size,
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
    depth_map,
    pair_output_paths,
    pair_writers,
    write_all_or_nothing,
    write_prediction,
)
from pipeline.engine.training_config import ModelConfig
from pipeline.models.inference import predict_disparity
from pipeline.runtime import resolve_device, resolve_precision
from pipeline.viz import colorize_depth, colorize_disparity, points_from_depth


def inference_target(device: torch.device | str = "auto",
                     precision: str = "auto") -> tuple[torch.device, str]:
    """The torch device ("auto", "cpu", "cuda" or a torch.device) and the precision resolved on
    it (pipeline.runtime); a UserError naming the setting when either cannot be used."""
    if not isinstance(device, torch.device):
        try:
            device = resolve_device(device)
        except (ValueError, RuntimeError) as error:  # unknown; 'cuda' without a GPU
            raise PredictionArgumentError(str(error)) from None
    return device, resolve_precision(precision, device)



@dataclass(frozen=True, eq=False)
class StereoPrediction:
    """One pair's prediction: `disparity` (H x W float32, px) of the `left` image (H x W x 3
    uint8 RGB), and with a `calibration` its depth, depth colours and point cloud.

    Everything is computed as `lrstereo predict` writes it: `save(out_dir)` writes the files of
    its one-pair form (the module docstring), `point_cloud()` is what its points.ply and
    `--format ply` hold.
    """

    left: np.ndarray
    disparity: np.ndarray
    calibration: PairCalibration | None = None

    def _required_calibration(self, what: str) -> PairCalibration:
        if self.calibration is None:
            raise PredictionArgumentError(f"{what} needs the focal length and baseline: give "
                                          "predict(..., focal=F_PX, baseline=B_M)")
        return self.calibration

    @property
    def depth(self) -> np.ndarray | None:
        """H x W float32 depth in metres, Z = f * B / d, 0 where d <= MIN_DISPARITY; None without
        a calibration."""
        if self.calibration is None:
            return None
        return depth_map(self.disparity, self.calibration.focal, self.calibration.baseline)

    @property
    def colored_disparity(self) -> np.ndarray:
        """H x W x 3 uint8 RGB: the KITTI colour scale (disparity_color.png)."""
        return colorize_disparity(self.disparity)

    def colored_depth(self, max_depth: float = DEFAULT_POINT_CLOUD_MAX_DEPTH) -> np.ndarray:
        """H x W x 3 uint8 RGB: red = near to blue = max_depth (m) (depth_color.png)."""
        calibration = self._required_calibration("colored_depth")
        check_depth_arguments(calibration.focal, calibration.baseline, calibration.cx,
                              calibration.cy, max_depth)
        return colorize_depth(self.depth, max_depth)

    def point_cloud(self, max_depth: float = DEFAULT_POINT_CLOUD_MAX_DEPTH
                    ) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) float32 points (x right, y down, z forward, m; left camera frame) of the pixels
        with depth <= max_depth, and their (N, 3) uint8 colours from the left image."""
        calibration = self._required_calibration("point_cloud")
        check_depth_arguments(calibration.focal, calibration.baseline, calibration.cx,
                              calibration.cy, max_depth)
        cx, cy = calibration.principal_point(self.disparity.shape)
        return points_from_depth(self.depth, self.left, calibration.focal, cx, cy, max_depth)

    def save(self, out_dir, max_depth: float = DEFAULT_POINT_CLOUD_MAX_DEPTH) -> dict[str, Path]:
        """Write disparity.png, disparity_color.png and with a calibration depth.npy, depth.png,
        depth_color.png and points.ply into out_dir, all or none; returns {name: path}."""
        if self.calibration is None:
            return write_prediction(out_dir, self.left, self.disparity, max_depth=max_depth)
        known = self.calibration
        return write_prediction(out_dir, self.left, self.disparity, known.focal, known.baseline,
                                known.cx, known.cy, max_depth)



class StereoModel:
    """A PSMNet ready to predict: `network` (eval mode) with its `config` (ModelConfig), the
    `device` it runs on and the `precision` (resolved: fp32, bf16 or fp16) of its forward pass.

        model = StereoModel.load("models/finetune/model.pt")
        prediction = model.predict("left.png", "right.png", focal=721.5, baseline=0.54)
    """

    def __init__(self, network: torch.nn.Module, config: ModelConfig,
                 device: torch.device | str = "auto", precision: str = "auto",
                 checkpoint=None):
        self.device, self.precision = inference_target(device, precision)
        self.network = network.to(self.device).eval()
        self.config = config
        self.checkpoint = None if checkpoint is None else Path(checkpoint)

    @classmethod
    def load(cls, checkpoint, device: torch.device | str = "auto", precision: str = "auto", *,
             maxdisp: int | None = None, width: int | None = None,
             num_hourglasses: int | None = None, variant: str | None = None,
             align_corners: bool | None = None, negate_cost: bool | None = None
             ) -> StereoModel:
        """The model of a checkpoint: a model.pt written by the trainer (its settings are read
        from it; a setting given must agree), or one without settings, such as the original
        PSMNet's .tar, with at least maxdisp and align_corners given (the original's: 192 and
        True, README "Start from published weights"; width, num_hourglasses, variant and
        negate_cost default to its 32, 3, "stackhourglass", False).

        device: "auto" (the GPU when there is one), "cpu", "cuda" or a torch.device; precision:
        "auto" (fp16 on CUDA, bf16 on a CPU with bf16 in hardware, else fp32), "fp32", "bf16" or
        "fp16" (CUDA only). A UserError names the file or setting that cannot be used.
        """
        settings = {"maxdisp": maxdisp, "width": width, "num_hourglasses": num_hourglasses,
                    "variant": variant, "align_corners": align_corners,
                    "negate_cost": negate_cost}
        torch_device, resolved = inference_target(device, precision)
        network, config = load_model(checkpoint, torch_device, settings)
        return cls(network, config, torch_device, resolved, checkpoint)

    def predict(self, left, right, focal: float | None = None, baseline: float | None = None,
                cx: float | None = None, cy: float | None = None) -> StereoPrediction:
        """The prediction of one rectified pair, two image files or two H x W x 3 uint8 RGB
        arrays of any (one) size. With the focal length (px) and baseline (m) it has depth and a
        point cloud too; the principal point (cx, cy) defaults to the image centre."""
        check_depth_arguments(focal, baseline, cx, cy, DEFAULT_POINT_CLOUD_MAX_DEPTH)
        left_rgb, right_rgb = read_pair(left, right)
        check_pair_size(*left_rgb.shape[:2], self.config.maxdisp)
        disparity = predict_disparity(self.network, left_rgb, right_rgb, self.device,
                                      self.precision)
        calibration = None if focal is None else PairCalibration(focal, baseline, cx, cy)
        return StereoPrediction(left_rgb, disparity, calibration)

    def __repr__(self) -> str:
        settings = ", ".join(f"{name}={getattr(self.config, name)!r}"
                             for name in MODEL_SETTING_FLAGS)
        return (f"StereoModel({settings}, device={str(self.device)!r}, "
                f"precision={self.precision!r})")



def predict_files(checkpoint, left_path, right_path, out_dir, focal: float | None = None,
                  baseline: float | None = None, cx: float | None = None, cy: float | None = None,
                  device: str = "auto", max_depth: float = DEFAULT_POINT_CLOUD_MAX_DEPTH,
                  precision: str = "fp32", settings: Mapping | None = None) -> dict[str, Path]:
    """Load the checkpoint (`settings`: as `load_model`), predict the pair of image files, write
    the outputs; returns {name: path}.

    Every argument is checked before inference (the calibration and output folder even before
    the model is loaded); a bad one raises a UserError naming it (PredictionArgumentError,
    DataFormatError for an image, CheckpointError, ModelSettingsError) and writes nothing.
    """
    check_depth_arguments(focal, baseline, cx, cy, max_depth)
    check_output_folder(out_dir, with_depth=focal is not None)
    settings = checked_model_settings(settings)
    torch_device, precision = inference_target(device, precision)
    left_rgb, right_rgb = read_pair(left_path, right_path)
    model = StereoModel.load(checkpoint, torch_device, precision, **settings)
    prediction = model.predict(left_rgb, right_rgb, focal, baseline, cx, cy)
    return prediction.save(out_dir, max_depth)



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
                  progress: bool = True, precision: str = "fp32",
                  settings: Mapping | None = None) -> BatchResult:
    """Predict each pair one at a time and write its outputs in `formats` (all or none per
    pair); a pair whose outputs all exist is skipped unless `overwrite`.

    `calibration` (the --focal/--baseline flags) applies to every pair; pairs with a KITTI
    calibration file use theirs; `settings` are the model's, as `load_model` takes them. The
    arguments, calibration files and output paths are checked before the model is loaded. An image that cannot be read, or a pair of two sizes, stops the
    run with a DataFormatError naming the file; the pairs written before it stay, so a rerun
    goes on from there.
    """
    out_dir = Path(out_dir)
    _check_batch_arguments(out_dir, formats, method_name, calibration, max_depth)
    settings = checked_model_settings(settings)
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

    model = StereoModel.load(checkpoint, device, precision, **settings)
    for pair, known, paths in tqdm(todo, desc="predict", unit="pair", disable=not progress):
        started = time.perf_counter()
        left_rgb, right_rgb = read_pair(pair.left, pair.right)
        model_started = time.perf_counter()
        # one pair at a time through the padded full-image path: any size, sizes may differ
        try:
            disparity = model.predict(left_rgb, right_rgb).disparity  # waits for it
        except PredictionInputError as error:  # a pair too small for the model, say: name it
            raise PredictionInputError(f"pair {pair.name} ({pair.left}): {error}") from error
        model_seconds = time.perf_counter() - model_started
        # the writer makes the folders, and says in one line why it cannot
        write_all_or_nothing(pair_writers(paths, left_rgb, disparity, known, max_depth,
                                            model_seconds))
        result.predicted.append(pair.name)
        result.model_seconds.append(model_seconds)
        result.seconds.append(time.perf_counter() - started)
    return result
