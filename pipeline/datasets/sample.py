"""The one sample type every dataset reader returns."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class StereoSample:
    """One rectified stereo pair with its ground truth, in the left camera's frame.

    Images are H x W x 3 uint8 RGB. `disparity` is float32 px, 0 where `valid` is False.
    `foreground` is the dataset's own vehicle mask where it has one (KITTI's obj_map > 0),
    else None; the detector's masks are attached separately by the training dataset.
    `metric_depth` is False where f * B / d is not in metres (Scene Flow's unit baseline).
    """

    image_id: str
    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    valid: np.ndarray
    focal: float
    baseline: float
    foreground: np.ndarray | None = None
    metric_depth: bool = True

    @property
    def focal_baseline(self) -> float:
        return self.focal * self.baseline
