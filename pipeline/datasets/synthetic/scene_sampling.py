"""Drawing a random street scene: make_scene and its steps.

Every draw comes from one generator seeded with (seed, index), in a fixed order (road, roadside,
vehicles, backdrop, lighting, colours, haze and seeds); changing that order changes every image.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from pipeline.classes import VEHICLE_CLASSES
from pipeline.datasets.synthetic.scene import BUILDING, FOLIAGE, TRUNK, WALL, Scene
from pipeline.datasets.synthetic.synth_config import SynthConfig
from pipeline.datasets.synthetic.vehicle_shapes import VEHICLE_PAINTS, VEHICLE_SHAPES, vehicle_parts

# Building colours (RGB 0..1) are muted.
BUILDING_COLOURS = np.array([
    [0.78, 0.72, 0.62], [0.60, 0.55, 0.50], [0.66, 0.42, 0.33], [0.72, 0.72, 0.70],
    [0.55, 0.58, 0.60], [0.82, 0.78, 0.68], [0.50, 0.45, 0.40],
])


def make_scene(config: SynthConfig, index: int) -> Scene:
    """Draw scene `index` of `config` from its own generator seeded with (seed, index)."""
    rng = np.random.default_rng([config.seed, index])
    ground_y = config.camera_height
    road = _lay_out_road(rng)
    boxes = _Boxes()
    # The backdrop's depth is drawn first: the roadside ends some way before it.
    backdrop_depth = float(rng.uniform(*config.backdrop_distance))
    street_end = float(rng.uniform(0.45, 0.8)) * backdrop_depth
    for side, kerb in zip((-1, 1), road.sidewalks):
        _line_roadside(rng, boxes, side, kerb, street_end, ground_y)
    vehicles = _place_vehicles(rng, config, road, boxes)
    hill, hill_base = _draw_hills(rng)
    face_shade = _draw_lighting(rng)
    colours = _draw_colours(rng)
    return Scene(
        camera_height=ground_y,
        road=(road.left, road.right),
        sidewalks=road.sidewalks,
        lane_lines=road.lane_lines,
        **boxes.scene_fields(),
        **_vehicle_fields(vehicles),
        backdrop_depth=backdrop_depth,
        hill=hill,
        hill_base=hill_base,
        colours=colours,
        face_shade=face_shade,
        visibility=float(rng.uniform(600.0, 1500.0)),
        texture_seed=int(rng.integers(0, 2**31)),
        noise_seed=int(rng.integers(0, 2**31)),
    )


@dataclass(frozen=True)
class _Road:
    """The carriageway's lanes and the sidewalks' outer edges (x in metres)."""

    lanes: int
    lane_width: float
    ego_lane: int  # the lane the rig drives in, 0 = leftmost
    left: float
    right: float
    lane_lines: np.ndarray
    sidewalks: tuple[float, float]


def _lay_out_road(rng) -> _Road:
    """Road: 2-4 lanes, the rig in one of them; sidewalks and a verge on both sides."""
    lanes = int(rng.integers(2, 5))
    lane_width = float(rng.uniform(3.2, 3.7))
    ego_lane = int(rng.integers(0, lanes))
    road_left = -(ego_lane + 0.5) * lane_width + float(rng.uniform(-0.4, 0.4))
    road_right = road_left + lanes * lane_width
    lane_lines = road_left + lane_width * np.arange(1, lanes)
    sidewalk_left = road_left - float(rng.uniform(1.5, 3.5))
    sidewalk_right = road_right + float(rng.uniform(1.5, 3.5))
    return _Road(lanes=lanes, lane_width=lane_width, ego_lane=ego_lane, left=road_left,
                 right=road_right, lane_lines=lane_lines, sidewalks=(sidewalk_left, sidewalk_right))


@dataclass
class _Boxes:
    """The scene's boxes as they are added: scenery first, then each vehicle's parts."""

    boxes: list = field(default_factory=list)
    materials: list = field(default_factory=list)
    colours: list = field(default_factory=list)
    owners: list = field(default_factory=list)

    def add(self, box, material, colour, owner=0):
        self.boxes.append(box)
        self.materials.append(material)
        self.colours.append(colour)
        self.owners.append(owner)

    def scene_fields(self) -> dict:
        """The Scene fields these boxes fill."""
        return {
            "boxes": np.array(self.boxes, dtype=np.float64).reshape(-1, 6),
            "box_material": np.array(self.materials, dtype=np.int64),
            "box_colour": np.array(self.colours, dtype=np.float64).reshape(-1, 3),
            "box_vehicle": np.array(self.owners, dtype=np.int64),
        }


def _line_roadside(rng, boxes: _Boxes, side: int, kerb: float, street_end: float, ground_y):
    """Roadside: segments of buildings, walls and trees with gaps, one side walked along z."""
    z = float(rng.uniform(-20.0, 0.0))
    while z < street_end:
        length = float(rng.uniform(6.0, 30.0))
        if rng.random() < 0.2:  # a gap: the verge and what lies behind show through
            z += float(rng.uniform(3.0, 25.0))
            continue
        setback = float(rng.uniform(0.0, 3.0))
        kind = rng.choice(3, p=[0.65, 0.13, 0.22])
        if kind == 2:
            _plant_trees(rng, boxes, side, kerb, z, length, ground_y)
        else:
            inner = kerb + side * setback
            height = float(rng.uniform(4.0, 20.0) if kind == 0 else rng.uniform(1.0, 2.5))
            depth = float(rng.uniform(6.0, 15.0))
            outer = inner + side * depth
            xs = (min(inner, outer), max(inner, outer))
            colour = BUILDING_COLOURS[rng.integers(len(BUILDING_COLOURS))] * rng.uniform(0.85, 1.1)
            boxes.add((xs[0], xs[1], ground_y - height, ground_y, z, z + length),
                      BUILDING if kind == 0 else WALL, colour)
        z += length + float(rng.uniform(0.0, 2.0))


def _plant_trees(rng, boxes: _Boxes, side: int, kerb: float, z: float, length: float, ground_y):
    """A row of trees, often on the sidewalk: trunks and crowns."""
    inner = kerb - side * float(rng.uniform(0.0, 1.5))
    spacing = float(rng.uniform(5.0, 9.0))
    for tz in np.arange(z, z + length, spacing):
        crown = float(rng.uniform(1.5, 3.0))
        xc = inner + side * crown
        trunk_top = ground_y - float(rng.uniform(1.8, 3.0))
        boxes.add((xc - 0.15, xc + 0.15, trunk_top, ground_y, tz - 0.15, tz + 0.15), TRUNK,
                  np.array([0.35, 0.25, 0.15]) * rng.uniform(0.8, 1.2))
        boxes.add((xc - crown, xc + crown, trunk_top - 2 * crown, trunk_top, tz - crown,
                   tz + crown), FOLIAGE, np.array([0.20, 0.38, 0.12]) * rng.uniform(0.7, 1.3))


class _Vehicle(NamedTuple):
    """One placed vehicle: its class, footprint (x0, x1, z0, z1), length axis and facing."""

    cls: str
    footprint: tuple
    length_axis: int
    facing: int


def _vehicle_fields(vehicles: list[_Vehicle]) -> dict:
    """The Scene fields the vehicles fill, numbered 1.. in list order."""
    return {
        "vehicle_classes": [vehicle.cls for vehicle in vehicles],
        "vehicle_footprints": np.array([vehicle.footprint for vehicle in vehicles],
                                       dtype=np.float64).reshape(-1, 4),
        "vehicle_length_axis": np.array([v.length_axis for v in vehicles], dtype=np.int64),
        "vehicle_facing": np.array([v.facing for v in vehicles], dtype=np.int64),
    }


def _place_vehicles(rng, config: SynthConfig, road: _Road, boxes: _Boxes) -> list[_Vehicle]:
    """Vehicles: in lanes (either direction), parked along the kerbs, a few crossing."""
    vehicles: list[_Vehicle] = []
    shares = np.array([VEHICLE_SHAPES[c].share for c in VEHICLE_CLASSES])
    wanted = int(rng.integers(config.vehicle_count[0], config.vehicle_count[1] + 1))
    for _ in range(wanted * 4):  # tries; crowded scenes keep fewer vehicles
        if len(vehicles) == wanted or len(vehicles) == 255:
            break
        cls = VEHICLE_CLASSES[rng.choice(len(VEHICLE_CLASSES), p=shares / shares.sum())]
        shape = VEHICLE_SHAPES[cls]
        width, height, length = (float(rng.uniform(*r)) for r in (shape.width, shape.height, shape.length))
        near = _sample_distance(rng, config)
        footprint, length_axis, facing = _place_footprint(rng, road, width, length, near)
        # The rig's own lane is clear for the first metres, and vehicles do not intersect.
        if footprint[2] < config.min_vehicle_distance:
            continue
        if any(_boxes_overlap(footprint, other.footprint, 0.6) for other in vehicles):
            continue
        number = len(vehicles) + 1
        if cls in ("bicycle", "motorcycle"):
            colour = VEHICLE_PAINTS[rng.integers(len(VEHICLE_PAINTS))] * 0.5
        else:
            colour = VEHICLE_PAINTS[rng.integers(len(VEHICLE_PAINTS))] * rng.uniform(0.9, 1.05)
        ground_y = config.camera_height
        for box, material in vehicle_parts(cls, *footprint, height, ground_y, length_axis):
            boxes.add(box, material, colour, number)
        vehicles.append(_Vehicle(cls, footprint, length_axis, facing))
    return vehicles


def _place_footprint(rng, road: _Road, width: float, length: float, near: float):
    """Where a vehicle stands, its near face `near` metres ahead: footprint, length axis, facing."""
    placement = rng.random()
    if placement < 0.1 and near > 12.0:  # crossing the street, length along x
        length_axis, facing = 0, 0
        xc = float(rng.uniform(road.left, road.right))
        return (xc - length / 2, xc + length / 2, near, near + width), length_axis, facing
    length_axis = 2
    if placement < 0.35:  # parked along a kerb
        side = rng.choice([-1, 1])
        xc = (road.left + width / 2 + 0.2) if side < 0 else (road.right - width / 2 - 0.2)
        facing = 1 if rng.random() < 0.7 else -1
    else:  # in a lane; lanes left of the rig's carry oncoming traffic more often
        lane = int(rng.integers(0, road.lanes))
        xc = road.left + (lane + 0.5) * road.lane_width + float(rng.uniform(-0.4, 0.4))
        facing = -1 if (lane < road.ego_lane and rng.random() < 0.7) else 1
    return (xc - width / 2, xc + width / 2, near, near + length), length_axis, facing


def _draw_hills(rng):
    """Far backdrop: a hill skyline, never lower than the camera so it closes the horizon."""
    hill = np.stack([rng.uniform(2.0, 10.0, 4), 1.0 / rng.uniform(15.0, 120.0, 4),
                     rng.uniform(0, 2 * np.pi, 4)], axis=1)
    hill_base = float(rng.uniform(4.0, 20.0))
    return hill, hill_base


def _draw_lighting(rng) -> np.ndarray:
    """Brightness per face orientation (-x, +x, -y, +y, -z, +z); the sun on the left or right."""
    sun = rng.uniform(0.55, 0.95)  # brightness of the face turned towards the sun
    brightness = rng.uniform(0.8, 1.15)
    face_shade = brightness * np.array([sun, 1.45 - sun, 1.0, 0.5, 0.85, 0.8])
    if rng.random() < 0.5:
        face_shade[[0, 1]] = face_shade[[1, 0]]
    return face_shade


def _draw_colours(rng) -> dict[str, np.ndarray]:
    """Colours of the ground, the hills and the sky, each varied a little per scene."""
    return {
        "asphalt": np.array([0.36, 0.36, 0.37]) * rng.uniform(0.8, 1.2),
        "sidewalk": np.array([0.62, 0.60, 0.56]) * rng.uniform(0.85, 1.1),
        "verge": np.array([0.30, 0.36, 0.18]) * rng.uniform(0.8, 1.25),
        "hill": np.array([0.30, 0.38, 0.28]) * rng.uniform(0.8, 1.2),
        "sky_top": np.array([0.35, 0.55, 0.85]) * rng.uniform(0.85, 1.1),
        "sky_horizon": np.array([0.80, 0.85, 0.90]) * rng.uniform(0.9, 1.05),
    }


def _boxes_overlap(a, b, margin: float) -> bool:
    """Footprints (x0, x1, z0, z1) overlap when grown by margin."""
    return a[0] - margin < b[1] and b[0] - margin < a[1] and a[2] - margin < b[3] and b[2] - margin < a[3]


def _sample_distance(rng, config: SynthConfig) -> float:
    """Distance of a vehicle's near face: uniform 3-20 m, or log-uniform from 20 m outwards."""
    near_limit = 20.0
    if rng.random() < config.near_vehicle_share:
        return float(rng.uniform(config.min_vehicle_distance, near_limit))
    return float(np.exp(rng.uniform(np.log(near_limit), np.log(config.max_vehicle_distance))))
