"""Disparity <-> depth for a rectified stereo rig: Z = f * B / d.

Works on numpy arrays and torch tensors alike. `focal` (px) and `baseline` (m) may be
scalars or arrays broadcastable to the disparity (one value per image in a batch).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# A disparity this small (px) already means a depth of f*B/1e-3 ~ 390 km on a KITTI rig:
# clamping here keeps Z finite without capping any depth a metric or loss cares about.
MIN_DISPARITY = 1e-3


@dataclass(frozen=True)
class StereoCalibration:
    """Focal length (px) of the rectified left camera and the stereo baseline (m)."""

    focal: float
    baseline: float

    @property
    def focal_baseline(self) -> float:
        """f * B in px * m: disparity = focal_baseline / depth."""
        return self.focal * self.baseline


def _clamp_min(values, minimum: float):
    if isinstance(values, np.ndarray) or np.isscalar(values):
        return np.maximum(values, minimum)
    return values.clamp(min=minimum)  # torch tensor: keeps autograd through unclamped values


def depth_from_disparity(disparity, focal, baseline, min_disparity: float = MIN_DISPARITY):
    """Depth Z = f * B / d, with d clamped below at `min_disparity` so Z stays finite."""
    return focal * baseline / _clamp_min(disparity, min_disparity)


def disparity_from_depth(depth, focal, baseline, min_depth: float = 1e-6):
    """Disparity d = f * B / Z, with Z clamped below at `min_depth`."""
    return focal * baseline / _clamp_min(depth, min_depth)
