"""What a street scene is: the Scene type, the surface codes of a cast ray and the box materials.

Ray casting and shading read a Scene; scene_sampling draws one at random.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Surface codes of a cast ray; box k has code FIRST_BOX + k.
SKY, GROUND, BACKDROP, FIRST_BOX = -1, 0, 1, 2

# Box materials.
BUILDING, WALL, TRUNK, FOLIAGE, BODY, GLASS, BIKE = range(7)


@dataclass
class Scene:
    """One street scene in the left camera's frame (x right, y down, z forward, metres)."""

    camera_height: float
    road: tuple[float, float]  # x range of the carriageway
    sidewalks: tuple[float, float]  # outer x edges of the left and right sidewalks
    lane_lines: np.ndarray  # x of lane boundaries inside the road (dashed)
    boxes: np.ndarray  # (M, 6) x0, x1, y0, y1, z0, z1
    box_material: np.ndarray  # (M,) int
    box_colour: np.ndarray  # (M, 3)
    box_vehicle: np.ndarray  # (M,) 1-based vehicle number, 0 for scenery
    vehicle_classes: list[str]
    vehicle_footprints: np.ndarray  # (V, 4) x0, x1, z0, z1, for shadows and wheels
    vehicle_length_axis: np.ndarray  # (V,) 0 when the vehicle's length runs along x, 2 along z
    vehicle_facing: np.ndarray  # (V,) +1 driving away (rear visible), -1 oncoming
    backdrop_depth: float
    hill: np.ndarray  # (K, 3) amplitude, angular frequency, phase of the hill skyline
    hill_base: float
    colours: dict[str, np.ndarray] = field(default_factory=dict)
    face_shade: np.ndarray = field(default_factory=lambda: np.ones(6))  # -x, +x, -y, +y, -z, +z
    visibility: float = 1000.0  # haze: fraction exp(-Z / visibility) of the colour survives
    texture_seed: int = 0
    noise_seed: int = 0
