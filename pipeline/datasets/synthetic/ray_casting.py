"""Ray casting: the first surface (ground, backdrop hills, a box, or sky) each pixel's ray hits.

A view's rays are cast together with numpy (boxes one at a time), so depth is exact per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.datasets.synthetic.scene import BACKDROP, FIRST_BOX, GROUND, SKY, Scene
from pipeline.datasets.synthetic.synth_config import SynthConfig


@dataclass
class RayHits:
    """First hit of one ray per pixel: depth Z (inf for sky), surface code, hit face."""

    depth: np.ndarray  # (H, W) float64
    surface: np.ndarray  # (H, W) int64: SKY, GROUND, BACKDROP or FIRST_BOX + box index
    axis: np.ndarray  # (H, W) int64: axis of the hit face's normal (0 x, 1 y, 2 z); boxes only
    sign: np.ndarray  # (H, W) int64: +1 / -1, direction of that normal


def hill_top(scene: Scene, x):
    """y (down) of the backdrop's skyline above world x."""
    x = np.asarray(x, dtype=np.float64)
    height = np.full(x.shape, scene.hill_base)
    for amplitude, frequency, phase in scene.hill:
        height += amplitude * np.sin(frequency * x + phase)
    return scene.camera_height - np.maximum(height, scene.camera_height + 1.0)


def cast_rays(scene: Scene, config: SynthConfig, origin_x: float, columns: np.ndarray) -> RayHits:
    """Cast from camera centre (origin_x, 0, 0) one ray through (column, row) per array entry.

    `columns` is H x W (fractional columns allowed); entry [r, c] is a ray through image row r.
    Rays are (dx, dy, 1), so the ray parameter t equals depth Z.
    """
    height, width = columns.shape
    dx = (columns - config.cx) / config.focal
    dy = ((np.arange(height, dtype=np.float64) - config.cy) / config.focal)[:, None] * np.ones((1, width))

    depth = np.full((height, width), np.inf)
    surface = np.full((height, width), SKY, dtype=np.int64)
    axis = np.zeros((height, width), dtype=np.int64)
    sign = np.zeros((height, width), dtype=np.int64)

    # Backdrop: a vertical plane at the backdrop depth, covered below the hill skyline.
    z_far = scene.backdrop_depth
    covered = dy * z_far >= hill_top(scene, origin_x + dx * z_far)
    depth[covered] = z_far
    surface[covered] = BACKDROP

    # Ground plane y = camera height, hit by rays pointing down.
    with np.errstate(divide="ignore"):
        t_ground = np.where(dy > 0, scene.camera_height / np.where(dy > 0, dy, 1.0), np.inf)
    closer = t_ground < depth
    depth[closer] = t_ground[closer]
    surface[closer] = GROUND

    # Boxes, one at a time over the pixels inside the box's projected bounding rectangle.
    for k, (x0, x1, y0, y1, z0, z1) in enumerate(scene.boxes):
        near_z = max(z0, 0.1)
        if z1 <= near_z:
            continue
        corner_x = np.array([x0, x1, x0, x1]) - origin_x
        corner_y = np.array([y0, y0, y1, y1])
        us = config.cx + config.focal * np.concatenate([corner_x / near_z, corner_x / z1])
        vs = config.cy + config.focal * np.concatenate([corner_y / near_z, corner_y / z1])
        row0, row1 = max(int(np.floor(vs.min())), 0), min(int(np.ceil(vs.max())) + 1, height)
        if row0 >= row1:
            continue
        band = np.s_[row0:row1]
        inside = (columns[band] >= us.min() - 1) & (columns[band] <= us.max() + 1)
        rows, cols = np.nonzero(inside)
        if rows.size == 0:
            continue
        rows += row0
        rdx, rdy = dx[rows, cols], dy[rows, cols]
        with np.errstate(divide="ignore", invalid="ignore"):
            tx0, tx1 = (x0 - origin_x) / rdx, (x1 - origin_x) / rdx
            ty0, ty1 = y0 / rdy, y1 / rdy
        t_near_x, t_far_x = np.minimum(tx0, tx1), np.maximum(tx0, tx1)
        t_near_y, t_far_y = np.minimum(ty0, ty1), np.maximum(ty0, ty1)
        t_near = np.maximum(np.maximum(t_near_x, t_near_y), z0)
        t_far = np.minimum(np.minimum(t_far_x, t_far_y), z1)
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < depth[rows, cols])
        if not hit.any():
            continue
        rows, cols, t_hit = rows[hit], cols[hit], t_near[hit]
        # The entering face is the slab whose near bound was the largest.
        face_axis = np.where(t_hit == z0, 2, np.where(t_hit == t_near_y[hit], 1, 0))
        direction = np.where(face_axis == 0, rdx[hit], np.where(face_axis == 1, rdy[hit], 1.0))
        depth[rows, cols] = t_hit
        surface[rows, cols] = FIRST_BOX + k
        axis[rows, cols] = face_axis
        sign[rows, cols] = np.where(direction > 0, -1, 1)
    return RayHits(depth=depth, surface=surface, axis=axis, sign=sign)
