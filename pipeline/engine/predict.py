"""Prediction for one stereo pair: disparity, and with a calibration depth and a point cloud.

Outputs, in the output folder:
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
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from pipeline.engine.checkpoint import read_model_config
from pipeline.engine.config import ModelConfig, build_model, resolve_device
from pipeline.engine.evaluate import predict_disparity
from pipeline.geometry import MIN_DISPARITY, depth_from_disparity
from pipeline.io import (
    KITTI_DISPARITY_SCALE,
    DataFormatError,
    read_image,
    write_disparity_png,
    write_image,
)
from pipeline.models import load_psmnet_checkpoint
from pipeline.viz import colorize_depth, colorize_disparity, points_from_depth, write_ply

# KITTI's depth benchmark stores depth PNGs as uint16 metres * 256, like its disparity PNGs.
DEPTH_PNG_SCALE = KITTI_DISPARITY_SCALE
DEFAULT_POINT_CLOUD_MAX_DEPTH = 80.0  # m: the paper's evaluation range


def load_model(checkpoint, device: torch.device | str = "cpu") -> tuple[torch.nn.Module, ModelConfig]:
    """The model saved in a model.pt by the trainer, rebuilt from its model_config, in eval mode."""
    model_config = ModelConfig(**read_model_config(checkpoint))
    model = build_model(model_config)
    load_psmnet_checkpoint(checkpoint, model, strict=True)
    return model.to(device).eval(), model_config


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
    """Write the outputs listed in the module docstring; returns {name: path}."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"disparity": out_dir / "disparity.png", "disparity_color": out_dir / "disparity_color.png"}
    write_disparity_png(paths["disparity"], disparity)
    write_image(paths["disparity_color"], colorize_disparity(disparity))
    if (focal is None) != (baseline is None):
        raise ValueError("give both the focal length (px) and the baseline (m) for depth, or neither")
    if focal is None:
        return paths

    if not focal > 0 or not baseline > 0:
        raise ValueError(f"focal ({focal}) and baseline ({baseline}) must be > 0")
    height, width = disparity.shape
    cx = (width - 1) / 2.0 if cx is None else cx
    cy = (height - 1) / 2.0 if cy is None else cy
    depth = depth_map(disparity, focal, baseline)
    paths.update({
        "depth_npy": out_dir / "depth.npy",
        "depth_png": out_dir / "depth.png",
        "depth_color": out_dir / "depth_color.png",
        "points": out_dir / "points.ply",
    })
    np.save(paths["depth_npy"], depth)
    write_depth_png(paths["depth_png"], depth)
    write_image(paths["depth_color"], colorize_depth(depth, max_depth))
    points, colors = points_from_depth(depth, left_rgb, focal, cx, cy, max_depth)
    write_ply(paths["points"], points, colors)
    return paths


def predict_files(checkpoint, left_path, right_path, out_dir, focal: float | None = None,
                  baseline: float | None = None, cx: float | None = None, cy: float | None = None,
                  device: str = "auto",
                  max_depth: float = DEFAULT_POINT_CLOUD_MAX_DEPTH) -> dict[str, Path]:
    """Load model.pt, predict the pair of image files, write the outputs; returns {name: path}."""
    left_rgb, right_rgb = read_image(left_path), read_image(right_path)
    if left_rgb.shape != right_rgb.shape:
        raise DataFormatError(
            right_path, f"right image is {right_rgb.shape[1]}x{right_rgb.shape[0]} but the left "
            f"image {left_path} is {left_rgb.shape[1]}x{left_rgb.shape[0]}: give a rectified pair "
            "of one size"
        )
    torch_device = resolve_device(device)
    model, _ = load_model(checkpoint, torch_device)
    disparity = predict_disparity(model, left_rgb, right_rgb, torch_device)
    return write_prediction(out_dir, left_rgb, disparity, focal, baseline, cx, cy, max_depth)
