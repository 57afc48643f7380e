"""Evaluating a model on a dataset: predict every image, write KITTI PNGs, score the folder.

    out_dir/disp_0/<image_id>.png      predictions, KITTI format (uint16, disparity * 256)
    out_dir/images/<image_id>_*.png    colour disparity, ground truth and error maps (first few)

Scoring goes through pipeline.prediction_scoring.evaluate_prediction_folder on the written PNGs, so the
metrics equal those of `lrstereo evaluate` on the same folder (including the 1/256 px
quantisation of the PNG format).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from pipeline.io import write_disparity_png, write_image
from pipeline.metrics import DEFAULT_DEPTH_EDGES
from pipeline.models.inference import predict_disparity
from pipeline.prediction_scoring import evaluate_prediction_folder
from pipeline.runtime import resolve_precision
from pipeline.viz import colorize_disparity, disparity_error_map

PREDICTIONS_FOLDER = "disp_0"
IMAGES_FOLDER = "images"


def write_visualisations(images_dir, image_id: str, prediction: np.ndarray, sample) -> None:
    """<id>_disparity.png, <id>_ground_truth.png (one colour scale) and <id>_error.png."""
    images_dir = Path(images_dir)
    gt = np.where(sample.valid, sample.disparity, 0.0)
    scale = float(gt.max()) if np.any(gt > 0) else None
    write_image(images_dir / f"{image_id}_disparity.png", colorize_disparity(prediction, scale))
    write_image(images_dir / f"{image_id}_ground_truth.png", colorize_disparity(gt, scale))
    write_image(images_dir / f"{image_id}_error.png",
                disparity_error_map(prediction, sample.disparity, sample.valid))


def evaluate_model(model: torch.nn.Module, reader, out_dir, depth_edges=DEFAULT_DEPTH_EDGES,
                   device: torch.device | str = "cpu", num_visualisations: int = 3,
                   progress: bool = True, masks=None, precision: str = "fp32") -> dict:
    """Predict every image of `reader` with `model`, write the PNGs, return the metrics dict.

    The metrics dict is that of pipeline.metrics.MetricsAccumulator.result() (the one of
    `lrstereo evaluate`): "d1", "epe", "bad1", "bad2" per group (all/fg/bg), "depth_epe",
    "depth_epe_fg", "depth_epe_bg" (and median/rel/bias/pixels) per depth bin, "pixels",
    "images". `masks` (a MaskStore) splits fg/bg where a sample has no foreground of its own
    (see evaluate_prediction_folder). precision: the forward pass's (pipeline.runtime).
    """
    device = torch.device(device)
    precision = resolve_precision(precision, device)  # once, not per image
    out_dir = Path(out_dir)
    predictions_dir = out_dir / PREDICTIONS_FOLDER
    images_dir = out_dir / IMAGES_FOLDER
    predictions_dir.mkdir(parents=True, exist_ok=True)
    images_dir.mkdir(parents=True, exist_ok=True)

    model = model.to(device)
    for index in tqdm(range(len(reader)), desc="predict", unit="image", disable=not progress):
        sample = reader[index]
        prediction = predict_disparity(model, sample.left, sample.right, device, precision)
        write_disparity_png(predictions_dir / f"{sample.image_id}.png", prediction)
        if index < num_visualisations:
            write_visualisations(images_dir, sample.image_id, prediction, sample)
    return evaluate_prediction_folder(predictions_dir, reader, depth_edges, progress=progress,
                                      masks=masks)

