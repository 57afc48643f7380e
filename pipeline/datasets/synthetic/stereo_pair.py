"""One stereo pair: both views of a scene, sensor noise, and which left pixels the right sees."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.datasets.synthetic.ray_casting import cast_rays
from pipeline.datasets.synthetic.scene import FIRST_BOX, Scene
from pipeline.datasets.synthetic.scene_sampling import make_scene
from pipeline.datasets.synthetic.shading import shade
from pipeline.datasets.synthetic.synth_config import SynthConfig
from pipeline.geometry import disparity_from_depth


@dataclass
class RenderedPair:
    """Both views of one scene and the left view's exact ground truth."""

    left: np.ndarray  # H x W x 3 uint8 RGB
    right: np.ndarray  # H x W x 3 uint8 RGB
    depth_left: np.ndarray  # H x W float64 metres, inf on sky
    depth_right: np.ndarray  # H x W float64 metres, inf on sky
    vehicle_left: np.ndarray  # H x W int64: 1-based vehicle number per pixel of the left view, 0 else
    visible_in_right: np.ndarray  # H x W bool: left pixel's point is seen by the right camera
    vehicle_classes: list[str]


def _to_uint8(image, noise_sigma: float, rng) -> np.ndarray:
    # Display gamma on linear colours, then independent sensor noise per view.
    values = 255.0 * np.power(image, 1 / 2.2)
    if noise_sigma > 0:
        values = values + rng.normal(0.0, noise_sigma, values.shape)
    return np.clip(np.round(values), 0, 255).astype(np.uint8)


def render_scene(scene: Scene, config: SynthConfig) -> RenderedPair:
    """Render the left and right views of `scene` and decide which left pixels the right sees."""
    height, width = config.height, config.width
    grid = np.broadcast_to(np.arange(width, dtype=np.float64), (height, width)).copy()
    baseline = config.baseline

    left_hits = cast_rays(scene, config, 0.0, grid)
    right_hits = cast_rays(scene, config, baseline, grid)
    rng = np.random.default_rng(scene.noise_seed)
    left = _to_uint8(shade(scene, config, left_hits, 0.0, grid), config.sensor_noise, rng)
    right = _to_uint8(shade(scene, config, right_hits, baseline, grid), config.sensor_noise, rng)

    # A left point is visible in the right view when it projects inside the right frame and the
    # right camera's ray towards it hits nothing nearer.
    has_depth = np.isfinite(left_hits.depth)
    disparity = np.where(has_depth, disparity_from_depth(np.where(has_depth, left_hits.depth, 1.0),
                                                         config.focal, baseline), 0.0)
    right_columns = grid - disparity
    in_frame = has_depth & (right_columns >= -0.5) & (right_columns <= width - 0.5)
    towards = cast_rays(scene, config, baseline, right_columns)
    unblocked = towards.depth >= left_hits.depth * (1 - 1e-6)
    visible = in_frame & unblocked

    vehicle = np.zeros((height, width), dtype=np.int64)
    on_box = left_hits.surface >= FIRST_BOX
    vehicle[on_box] = scene.box_vehicle[left_hits.surface[on_box] - FIRST_BOX]
    return RenderedPair(left=left, right=right, depth_left=left_hits.depth, depth_right=right_hits.depth,
                        vehicle_left=vehicle, visible_in_right=visible,
                        vehicle_classes=list(scene.vehicle_classes))


def render_example(config: SynthConfig, index: int) -> RenderedPair:
    """Render pair `index` of the benchmark `config` describes."""
    return render_scene(make_scene(config, index), config)
