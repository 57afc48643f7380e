"""OpenCV's semi-global block matching (StereoSGBM) as a classical baseline.

SGBM leaves pixels it cannot match (occlusions, uniqueness failures, speckles) without a
disparity. The KITTI benchmark scores dense maps, and so does `lrstereo evaluate`, so the holes
are filled as the KITTI devkit fills sparse submissions: each gap of a row takes the smaller
(farther) of the disparities at its two ends, since gaps are mostly occluded background.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.errors import UserError

# OpenCV's disparities are fixed point with 4 fractional bits
SGBM_DISPARITY_SCALE = 16.0


@dataclass(frozen=True)
class SGBMConfig:
    """StereoSGBM's settings. P1/P2 (smoothness penalties) follow OpenCV's suggested
    8 * channels * block^2 and 32 * channels * block^2; maxdisp is rounded up to a multiple of 16
    as OpenCV requires."""

    maxdisp: int = 128
    block_size: int = 5
    uniqueness_ratio: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    disp12_max_diff: int = 1

    def __post_init__(self):
        if self.maxdisp <= 0:
            raise ValueError(f"SGBM maxdisp must be > 0, got {self.maxdisp}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise ValueError(f"SGBM block_size must be odd and >= 1, got {self.block_size}")


class SGBMInputError(UserError, ValueError):
    """A pair SGBM cannot match at its settings."""


def num_disparities(config: SGBMConfig) -> int:
    """OpenCV's numDisparities: maxdisp rounded up to a multiple of 16."""
    return -(-config.maxdisp // 16) * 16


def make_matcher(config: SGBMConfig) -> cv2.StereoSGBM:
    channels = 3
    return cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=num_disparities(config),
        blockSize=config.block_size,
        P1=8 * channels * config.block_size ** 2,
        P2=32 * channels * config.block_size ** 2,
        disp12MaxDiff=config.disp12_max_diff,
        uniquenessRatio=config.uniqueness_ratio,
        speckleWindowSize=config.speckle_window,
        speckleRange=config.speckle_range,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )


def fill_invalid_disparities(disparity: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill each row's gaps with the smaller of the valid disparities at the gap's two ends (the
    one valid end at a border); a row with no valid pixel gets 0 everywhere."""
    height, width = disparity.shape
    columns = np.arange(width)
    # index of the nearest valid pixel at or left of each pixel (-1: none), and at or right (width: none)
    left_index = np.maximum.accumulate(np.where(valid, columns, -1), axis=1)
    right_index = np.minimum.accumulate(np.where(valid, columns, width)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(height)[:, None]
    padded = np.concatenate([disparity, np.full((height, 1), np.inf, disparity.dtype)], axis=1)
    left_value = np.where(left_index >= 0, padded[rows, left_index], np.inf)
    right_value = padded[rows, np.minimum(right_index, width)]
    filled = np.minimum(left_value, right_value)
    filled = np.where(np.isfinite(filled), filled, 0.0)
    return np.where(valid, disparity, filled).astype(np.float32)


def sgbm_disparity(left: np.ndarray, right: np.ndarray, config: SGBMConfig = SGBMConfig()
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Disparity (float32 px, dense after filling) of an RGB uint8 pair, and SGBM's own valid
    mask (the pixels it matched, before filling). A pair not wider than numDisparities is
    refused (SGBMInputError): OpenCV fails an assertion on it, or crashes the process."""
    width = left.shape[1]
    if width <= num_disparities(config):
        raise SGBMInputError(f"the pair is {width} px wide: SGBM with maxdisp {config.maxdisp} "
                             f"matches over {num_disparities(config)} disparities and needs at "
                             f"least {num_disparities(config) + 1} px; pass a smaller --maxdisp")
    raw = make_matcher(config).compute(left, right).astype(np.float32) / SGBM_DISPARITY_SCALE
    valid = raw > 0
    return fill_invalid_disparities(raw, valid), valid
