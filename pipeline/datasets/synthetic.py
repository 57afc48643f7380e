"""The embedded synthetic driving-stereo benchmark: procedural street scenes, exact ground truth.

A rectified stereo rig looks down a street: the left camera sits at the origin, the right camera
at +B along x (x right, y down, z forward, metres). A world point at depth Z is seen at column
u_left = cx + f * X / Z and u_right = cx + f * (X - B) / Z, so its disparity is
d = u_left - u_right = f * B / Z > 0, with no approximation.

Scenes are made of a ground plane (road with lane markings, sidewalks, verge), roadside
buildings, walls and trees at varying lateral offsets with gaps, vehicles (boxes with a cabin,
wheels, lights, a shadow) from about 3 m to beyond 100 m, a far backdrop of hills a few hundred
metres away, and sky. Each view is rendered by casting one ray per pixel centre through all
primitives at once (numpy), so depth is exact per pixel. Every surface is textured as a function
of the WORLD point it shows, never of the pixel, so both views see the same texture at the same
point and matching is possible. Texture is band-limited to the pixel footprint at the point's
depth: noise octaves finer than about two pixels there are faded out, and stripes (lane
markings, windows, tiles) are box-filtered over the footprint; far surfaces therefore do not
alias differently in the two views.

Default rig and why:
- 128 x 416 px, f = 360 px, B = 1.08 m: f * B = 389 px*m, the KITTI 2015 relation between
  disparity and depth (80 m ~ 4.9 px, 20 m ~ 19 px, 5 m ~ 78 px), at about a third of KITTI's
  resolution so that a CPU pipeline stays fast. The horizontal field of view is 60 degrees
  (KITTI: 81). The default model's max disparity of 128 px is reached at 3.0 m.
- Camera 1.65 m above the road, as KITTI's. The principal point row cy = 0.09 * H (11.5 px)
  puts the horizon high in the frame: the frame is the lower part of a KITTI frame, the part its
  LiDAR ground truth covers (KITTI's ground truth ends a few degrees above the horizon, ~12 px
  at f = 360). The bottom row shows the road at f * h / (H - 1 - cy) ~ 5.1 m; as in KITTI, 29 %
  of the rows below the horizon show road beyond 20 m.

Ground truth, as in KITTI 2015: disp_occ_0 holds f * B / Z of the left view on every pixel that
is not sky (dense), or with `sparse=True` only on LiDAR-like scan lines; disp_noc_0 is disp_occ_0
minus the pixels hidden in the right view or outside its frame, decided by casting a ray from
the right camera to each left point. obj_map holds one value 1..255 per visible vehicle.

Scene statistics (horizon row, vehicle count and distances, building offsets, trees on the
sidewalks) are chosen so that the pixel distribution is close to KITTI 2015's (paper Table 1:
fg 14.9 % <= 20 m, 1.9 % > 20 m; bg 64.8 % <= 20 m, 18.4 % > 20 m);
`pipeline.pixel_statistics.pixel_statistics` measures it (about 14.8 / 2.0 / 64.1 / 19.2 % over 100
default images each of seeds 7 and 2021).

Deterministic: image i of a config is drawn from numpy's Generator seeded with (seed, i), so the
same config writes byte-identical files, and any subset of images can be rendered alone.
"""

from __future__ import annotations

import json
import os
import shutil
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.classes import VEHICLE_CLASSES
from pipeline.errors import UserError
from pipeline.geometry import StereoCalibration, disparity_from_depth
from pipeline.io import (
    CALIB_KEYS,
    write_calibration,
    write_disparity_png,
    write_image,
    write_label_png,
)


@dataclass(frozen=True)
class SynthConfig:
    """What to render. Lengths in metres, focal length in pixels."""

    num_images: int = 200
    seed: int = 0
    height: int = 128
    width: int = 416
    focal: float = 360.0
    baseline: float = 1.08
    camera_height: float = 1.65
    horizon_fraction: float = 0.09  # principal point row cy = horizon_fraction * height
    sparse: bool = False  # ground truth on LiDAR-like scan lines only
    sparse_density: float = 0.3  # share of image rows that carry a scan line when sparse
    vehicle_count: tuple[int, int] = (3, 10)  # inclusive range per image
    near_vehicle_share: float = 0.38  # share of vehicles placed 3-20 m ahead
    min_vehicle_distance: float = 3.0
    max_vehicle_distance: float = 120.0
    backdrop_distance: tuple[float, float] = (200.0, 400.0)
    sensor_noise: float = 1.5  # std of independent Gaussian pixel noise per view, 0..255 scale

    @property
    def calibration(self) -> StereoCalibration:
        return StereoCalibration(focal=self.focal, baseline=self.baseline)

    @property
    def cx(self) -> float:
        return self.width / 2.0

    @property
    def cy(self) -> float:
        return self.horizon_fraction * self.height


def image_id(index: int) -> str:
    """KITTI 2015 naming: pair i is NNNNNN_10."""
    return f"{index:06d}_10"


# --- scene description ----------------------------------------------------------------------

# Surface codes of a cast ray; box k has code FIRST_BOX + k.
SKY, GROUND, BACKDROP, FIRST_BOX = -1, 0, 1, 2

# Box materials.
BUILDING, WALL, TRUNK, FOLIAGE, BODY, GLASS, BIKE = range(7)

@dataclass(frozen=True)
class VehicleShape:
    """How common a vehicle class is and its size ranges in metres."""

    share: float
    width: tuple[float, float]
    height: tuple[float, float]
    length: tuple[float, float]


# Cars most common; vans, trucks and buses bigger; bicycles and motorcycles small and thin.
VEHICLE_SHAPES = {
    "car": VehicleShape(0.58, width=(1.6, 1.9), height=(1.4, 1.6), length=(3.8, 4.8)),
    "van": VehicleShape(0.12, width=(1.9, 2.1), height=(1.9, 2.4), length=(4.6, 5.6)),
    "truck": VehicleShape(0.08, width=(2.3, 2.5), height=(2.8, 3.8), length=(6.0, 10.0)),
    "bus": VehicleShape(0.05, width=(2.5, 2.55), height=(3.0, 3.4), length=(10.0, 12.0)),
    "bicycle": VehicleShape(0.08, width=(0.45, 0.6), height=(1.0, 1.15), length=(1.6, 1.8)),
    "motorcycle": VehicleShape(0.09, width=(0.7, 0.9), height=(1.1, 1.3), length=(1.9, 2.2)),
}
assert set(VEHICLE_SHAPES) == set(VEHICLE_CLASSES), "one shape per vehicle class"

# Paint colours (RGB 0..1): cars are white, black, silver, red, blue, ...; buildings are muted.
VEHICLE_PAINTS = np.array([
    [0.92, 0.92, 0.90], [0.08, 0.08, 0.09], [0.62, 0.64, 0.66], [0.70, 0.08, 0.07],
    [0.10, 0.22, 0.60], [0.05, 0.30, 0.18], [0.85, 0.70, 0.10], [0.45, 0.10, 0.35],
    [0.90, 0.40, 0.05], [0.30, 0.30, 0.34],
])
BUILDING_COLOURS = np.array([
    [0.78, 0.72, 0.62], [0.60, 0.55, 0.50], [0.66, 0.42, 0.33], [0.72, 0.72, 0.70],
    [0.55, 0.58, 0.60], [0.82, 0.78, 0.68], [0.50, 0.45, 0.40],
])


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


def _boxes_overlap(a, b, margin: float) -> bool:
    """Footprints (x0, x1, z0, z1) overlap when grown by margin."""
    return a[0] - margin < b[1] and b[0] - margin < a[1] and a[2] - margin < b[3] and b[2] - margin < a[3]


def _vehicle_parts(cls: str, x0, x1, z0, z1, height, ground_y, length_axis):
    """Boxes (x0, x1, y0, y1, z0, z1) and materials making up one vehicle."""
    top = ground_y - height
    if cls in ("bicycle", "motorcycle"):
        return [((x0, x1, top, ground_y, z0, z1), BIKE)]
    # A lower body and an inset greenhouse (cabin) on top; vans, buses and trucks are boxier.
    body_share = {"car": 0.55, "van": 0.5, "bus": 0.45, "truck": 0.5}[cls]
    inset_across = 0.08 * (x1 - x0 if length_axis == 2 else z1 - z0)
    length = z1 - z0 if length_axis == 2 else x1 - x0
    # Along the length: the car's cabin sits in the middle, a van's and bus's spans almost all.
    front_inset, back_inset = {
        "car": (0.28, 0.2), "van": (0.22, 0.05), "bus": (0.03, 0.03), "truck": (0.0, 0.0),
    }[cls]
    body_top = ground_y - body_share * height
    parts = []
    if cls == "truck":
        # A cargo box behind a lower cab with a windscreen.
        cab = min(2.3, 0.35 * length)
        if length_axis == 2:
            cargo = (x0, x1, top, ground_y, z0, z1 - cab)
            cab_body = (x0, x1, body_top, ground_y, z1 - cab, z1)
            cab_glass = (x0 + inset_across, x1 - inset_across, ground_y - 0.8 * height, body_top,
                         z1 - cab, z1 - 0.2)
        else:
            cargo = (x0 + cab, x1, top, ground_y, z0, z1)
            cab_body = (x0, x0 + cab, body_top, ground_y, z0, z1)
            cab_glass = (x0 + 0.2, x0 + cab, ground_y - 0.8 * height, body_top,
                         z0 + inset_across, z1 - inset_across)
        return [(cargo, BODY), (cab_body, BODY), (cab_glass, GLASS)]
    parts.append(((x0, x1, body_top, ground_y, z0, z1), BODY))
    if length_axis == 2:
        glass = (x0 + inset_across, x1 - inset_across, top, body_top,
                 z0 + back_inset * length, z1 - front_inset * length)
    else:
        glass = (x0 + back_inset * length, x1 - front_inset * length, top, body_top,
                 z0 + inset_across, z1 - inset_across)
    parts.append((glass, GLASS))
    return parts


def _sample_distance(rng, config: SynthConfig) -> float:
    """Distance of a vehicle's near face: uniform 3-20 m, or log-uniform from 20 m outwards."""
    near_limit = 20.0
    if rng.random() < config.near_vehicle_share:
        return float(rng.uniform(config.min_vehicle_distance, near_limit))
    return float(np.exp(rng.uniform(np.log(near_limit), np.log(config.max_vehicle_distance))))


def make_scene(config: SynthConfig, index: int) -> Scene:
    """Draw scene `index` of `config` from its own generator seeded with (seed, index)."""
    rng = np.random.default_rng([config.seed, index])
    ground_y = config.camera_height

    # Road: 2-4 lanes, the rig in one of them; sidewalks and a verge on both sides.
    lanes = int(rng.integers(2, 5))
    lane_width = float(rng.uniform(3.2, 3.7))
    ego_lane = int(rng.integers(0, lanes))
    road_left = -(ego_lane + 0.5) * lane_width + float(rng.uniform(-0.4, 0.4))
    road_right = road_left + lanes * lane_width
    lane_lines = road_left + lane_width * np.arange(1, lanes)
    sidewalk_left = road_left - float(rng.uniform(1.5, 3.5))
    sidewalk_right = road_right + float(rng.uniform(1.5, 3.5))

    boxes, materials, box_colours, owners = [], [], [], []

    def add_box(box, material, colour, owner=0):
        boxes.append(box)
        materials.append(material)
        box_colours.append(colour)
        owners.append(owner)

    # Roadside: segments of buildings, walls and trees with gaps, each side walked along z.
    backdrop_depth = float(rng.uniform(*config.backdrop_distance))
    street_end = float(rng.uniform(0.45, 0.8)) * backdrop_depth
    for side in (-1, 1):
        kerb = sidewalk_left if side < 0 else sidewalk_right
        z = float(rng.uniform(-20.0, 0.0))
        while z < street_end:
            length = float(rng.uniform(6.0, 30.0))
            if rng.random() < 0.2:  # a gap: the verge and what lies behind show through
                z += float(rng.uniform(3.0, 25.0))
                continue
            setback = float(rng.uniform(0.0, 3.0))
            kind = rng.choice(3, p=[0.65, 0.13, 0.22])
            inner = kerb + side * setback
            if kind == 2:  # a row of trees, often on the sidewalk: trunks and crowns
                inner = kerb - side * float(rng.uniform(0.0, 1.5))
                spacing = float(rng.uniform(5.0, 9.0))
                for tz in np.arange(z, z + length, spacing):
                    crown = float(rng.uniform(1.5, 3.0))
                    xc = inner + side * crown
                    trunk_top = ground_y - float(rng.uniform(1.8, 3.0))
                    add_box((xc - 0.15, xc + 0.15, trunk_top, ground_y, tz - 0.15, tz + 0.15), TRUNK,
                            np.array([0.35, 0.25, 0.15]) * rng.uniform(0.8, 1.2))
                    add_box((xc - crown, xc + crown, trunk_top - 2 * crown, trunk_top, tz - crown,
                             tz + crown), FOLIAGE, np.array([0.20, 0.38, 0.12]) * rng.uniform(0.7, 1.3))
            else:
                height = float(rng.uniform(4.0, 20.0) if kind == 0 else rng.uniform(1.0, 2.5))
                depth = float(rng.uniform(6.0, 15.0))
                outer = inner + side * depth
                xs = (min(inner, outer), max(inner, outer))
                colour = BUILDING_COLOURS[rng.integers(len(BUILDING_COLOURS))] * rng.uniform(0.85, 1.1)
                add_box((xs[0], xs[1], ground_y - height, ground_y, z, z + length),
                        BUILDING if kind == 0 else WALL, colour)
            z += length + float(rng.uniform(0.0, 2.0))

    # Vehicles: in lanes (either direction), parked along the kerbs, a few crossing.
    vehicle_classes, footprints, length_axes, facings = [], [], [], []
    shares = np.array([VEHICLE_SHAPES[c].share for c in VEHICLE_CLASSES])
    wanted = int(rng.integers(config.vehicle_count[0], config.vehicle_count[1] + 1))
    for _ in range(wanted * 4):  # tries; crowded scenes keep fewer vehicles
        if len(vehicle_classes) == wanted or len(vehicle_classes) == 255:
            break
        cls = VEHICLE_CLASSES[rng.choice(len(VEHICLE_CLASSES), p=shares / shares.sum())]
        shape = VEHICLE_SHAPES[cls]
        width, height, length = (float(rng.uniform(*r)) for r in (shape.width, shape.height, shape.length))
        near = _sample_distance(rng, config)
        placement = rng.random()
        if placement < 0.1 and near > 12.0:  # crossing the street, length along x
            length_axis, facing = 0, 0
            xc = float(rng.uniform(road_left, road_right))
            footprint = (xc - length / 2, xc + length / 2, near, near + width)
        else:
            length_axis = 2
            if placement < 0.35:  # parked along a kerb
                side = rng.choice([-1, 1])
                xc = (road_left + width / 2 + 0.2) if side < 0 else (road_right - width / 2 - 0.2)
                facing = 1 if rng.random() < 0.7 else -1
            else:  # in a lane; lanes left of the rig's carry oncoming traffic more often
                lane = int(rng.integers(0, lanes))
                xc = road_left + (lane + 0.5) * lane_width + float(rng.uniform(-0.4, 0.4))
                facing = -1 if (lane < ego_lane and rng.random() < 0.7) else 1
            footprint = (xc - width / 2, xc + width / 2, near, near + length)
        # The rig's own lane is clear for the first metres, and vehicles do not intersect.
        if footprint[2] < config.min_vehicle_distance:
            continue
        if any(_boxes_overlap(footprint, other, 0.6) for other in footprints):
            continue
        number = len(vehicle_classes) + 1
        if cls in ("bicycle", "motorcycle"):
            colour = VEHICLE_PAINTS[rng.integers(len(VEHICLE_PAINTS))] * 0.5
        else:
            colour = VEHICLE_PAINTS[rng.integers(len(VEHICLE_PAINTS))] * rng.uniform(0.9, 1.05)
        for box, material in _vehicle_parts(cls, *footprint, height, ground_y, length_axis):
            add_box(box, material, colour, number)
        vehicle_classes.append(cls)
        footprints.append(footprint)
        length_axes.append(length_axis)
        facings.append(facing)

    # Far backdrop: a hill skyline, never lower than the camera so it closes the horizon.
    hill = np.stack([rng.uniform(2.0, 10.0, 4), 1.0 / rng.uniform(15.0, 120.0, 4),
                     rng.uniform(0, 2 * np.pi, 4)], axis=1)
    hill_base = float(rng.uniform(4.0, 20.0))

    sun = rng.uniform(0.55, 0.95)  # brightness of the face turned towards the sun
    brightness = rng.uniform(0.8, 1.15)
    face_shade = brightness * np.array([sun, 1.45 - sun, 1.0, 0.5, 0.85, 0.8])
    if rng.random() < 0.5:
        face_shade[[0, 1]] = face_shade[[1, 0]]
    colours = {
        "asphalt": np.array([0.36, 0.36, 0.37]) * rng.uniform(0.8, 1.2),
        "sidewalk": np.array([0.62, 0.60, 0.56]) * rng.uniform(0.85, 1.1),
        "verge": np.array([0.30, 0.36, 0.18]) * rng.uniform(0.8, 1.25),
        "hill": np.array([0.30, 0.38, 0.28]) * rng.uniform(0.8, 1.2),
        "sky_top": np.array([0.35, 0.55, 0.85]) * rng.uniform(0.85, 1.1),
        "sky_horizon": np.array([0.80, 0.85, 0.90]) * rng.uniform(0.9, 1.05),
    }
    return Scene(
        camera_height=ground_y,
        road=(road_left, road_right),
        sidewalks=(sidewalk_left, sidewalk_right),
        lane_lines=lane_lines,
        boxes=np.array(boxes, dtype=np.float64).reshape(-1, 6),
        box_material=np.array(materials, dtype=np.int64),
        box_colour=np.array(box_colours, dtype=np.float64).reshape(-1, 3),
        box_vehicle=np.array(owners, dtype=np.int64),
        vehicle_classes=vehicle_classes,
        vehicle_footprints=np.array(footprints, dtype=np.float64).reshape(-1, 4),
        vehicle_length_axis=np.array(length_axes, dtype=np.int64),
        vehicle_facing=np.array(facings, dtype=np.int64),
        backdrop_depth=backdrop_depth,
        hill=hill,
        hill_base=hill_base,
        colours=colours,
        face_shade=face_shade,
        visibility=float(rng.uniform(600.0, 1500.0)),
        texture_seed=int(rng.integers(0, 2**31)),
        noise_seed=int(rng.integers(0, 2**31)),
    )


# --- ray casting ----------------------------------------------------------------------------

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


# --- band-limited texture -------------------------------------------------------------------

def _hash01(ix, iy, seed: int):
    """A repeatable pseudo-random value in [0, 1) per integer lattice point."""
    h = ix.astype(np.uint32) * np.uint32(0x8DA6B343)
    h ^= iy.astype(np.uint32) * np.uint32(0xD8163841)
    h ^= np.uint32(seed & 0xFFFFFFFF)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    h *= np.uint32(0x297A2D39)
    h ^= h >> np.uint32(15)
    return h.astype(np.float64) * (1.0 / 2**32)


def _value_noise(s, t, seed: int):
    """Smoothly interpolated lattice noise in [0, 1) with unit lattice spacing."""
    i, j = np.floor(s), np.floor(t)
    fs, ft = s - i, t - j
    fs, ft = fs * fs * (3 - 2 * fs), ft * ft * (3 - 2 * ft)
    i, j = i.astype(np.int64), j.astype(np.int64)
    top = _hash01(i, j, seed) * (1 - fs) + _hash01(i + 1, j, seed) * fs
    bottom = _hash01(i, j + 1, seed) * (1 - fs) + _hash01(i + 1, j + 1, seed) * fs
    return top * (1 - ft) + bottom * ft


# An octave of noise fades out between these wavelengths, in pixel footprints (Nyquist is 2).
FADE_START, FADE_END = 2.0, 3.0


def band_limited_noise(s, t, footprint, seed: int, wavelength: float, octaves: int = 7,
                       gain: float = 1.0):
    """Octave noise at surface coordinates (s, t) in metres; std about 0.35, within [-3, 3].

    Octave k has wavelength `wavelength / 2**k` and amplitude `gain**k`; it fades out as its
    wavelength drops from FADE_END to FADE_START pixel footprints, so far surfaces lose their
    fine detail instead of aliasing (the way a mip-mapped texture does). The sum is scaled by
    the octaves' root-sum-square amplitude, so fine detail keeps its contrast near the camera.
    """
    total = np.zeros(np.shape(s))
    norm = 0.0
    amplitude = 1.0
    for octave in range(octaves):
        lam = wavelength / 2.0**octave
        weight = np.clip((lam / footprint - FADE_START) / (FADE_END - FADE_START), 0.0, 1.0)
        norm += amplitude**2
        active = weight > 0
        if active.any():
            noise = _value_noise(s[active] / lam, t[active] / lam, seed + 7919 * octave)
            total[active] += amplitude * weight[active] * (2.0 * noise - 1.0)
        amplitude *= gain
    return total / np.sqrt(norm)


def _square_wave_integral(x, period, duty):
    """Integral from 0 to x of the indicator of (x mod period) < duty * period."""
    n = np.floor(x / period)
    return n * duty * period + np.minimum(x - n * period, duty * period)


def filtered_square_wave(x, period, duty, footprint):
    """Box filter of width `footprint` over a square wave: share of the footprint that is 'on'."""
    w = np.maximum(footprint, 1e-6)
    return (_square_wave_integral(x + w / 2, period, duty) - _square_wave_integral(x - w / 2, period, duty)) / w


def filtered_band(x, low, high, footprint):
    """Share of a footprint-wide box around x that lies inside [low, high]."""
    w = np.maximum(footprint, 1e-6)
    return (np.clip(x + w / 2, low, high) - np.clip(x - w / 2, low, high)) / w


def _disc(a, b, ca, cb, radius, footprint):
    """Antialiased coverage of a disc of `radius` around (ca, cb)."""
    distance = np.hypot(a - ca, b - cb)
    return np.clip((radius - distance) / np.maximum(footprint, 1e-6) + 0.5, 0.0, 1.0)


def _mix(base, colour, amount):
    return base * (1 - amount[:, None]) + np.asarray(colour) * amount[:, None]


# --- shading --------------------------------------------------------------------------------

def shade(scene: Scene, config: SynthConfig, hits: RayHits, origin_x: float, columns: np.ndarray):
    """Linear RGB in [0, 1] (H x W x 3) for each hit, a function of the world point only."""
    height, width = columns.shape
    dx = (columns - config.cx) / config.focal
    dy = ((np.arange(height, dtype=np.float64) - config.cy) / config.focal)[:, None] * np.ones((1, width))
    image = np.zeros((height, width, 3))
    seed = scene.texture_seed
    pixel = 1.0 / config.focal  # angular size of a pixel (rad)
    rig_x = config.baseline / 2  # footprints use the rig centre so both views agree exactly
    ground_y = scene.camera_height

    # Sky: a gradient and faint clouds in direction coordinates (infinitely far: no disparity).
    sky = hits.surface == SKY
    if sky.any():
        up = np.clip(-dy[sky] * 3.0, 0.0, 1.0)[:, None]
        colour = scene.colours["sky_horizon"] * (1 - up) + scene.colours["sky_top"] * up
        clouds = band_limited_noise(dx[sky] * 8.0, dy[sky] * 24.0, np.full(up.shape[0], pixel * 8.0),
                                    seed + 1, 1.5, octaves=4)
        image[sky] = colour + 0.12 * np.clip(clouds, 0, 1)[:, None]

    depth = np.where(np.isfinite(hits.depth), hits.depth, 0.0)
    x = origin_x + dx * depth  # world point of every hit
    y = dy * depth
    z = depth

    # Ground: road with lane markings and vehicle shadows, sidewalks with tiles, a grass verge.
    ground = hits.surface == GROUND
    if ground.any():
        gx, gz = x[ground], z[ground]
        across = gz * pixel  # footprint across the road
        along = gz * pixel * gz / ground_y  # grazing view: footprint along the road is longer
        road_left, road_right = scene.road
        in_road = filtered_band(gx, road_left, road_right, across)
        in_verge = 1 - filtered_band(gx, *scene.sidewalks, across)
        grain = band_limited_noise(gx, gz / 4.0, np.maximum(across, along / 4.0), seed + 2, 1.0)
        patches = band_limited_noise(gx, gz, np.maximum(across, along), seed + 3, 8.0, octaves=3)
        asphalt = scene.colours["asphalt"] * (1 + 0.55 * grain + 0.25 * patches)[:, None]
        tiles = filtered_square_wave(gx, 0.6, 0.92, across) * filtered_square_wave(gz, 0.6, 0.92, along)
        sidewalk = scene.colours["sidewalk"] * (0.85 + 0.15 * tiles + 0.3 * grain)[:, None]
        verge = scene.colours["verge"] * (1 + 0.7 * band_limited_noise(
            gx, gz / 2.0, np.maximum(across, along / 2.0), seed + 4, 3.0))[:, None]
        colour = sidewalk * (1 - in_road[:, None]) + asphalt * in_road[:, None]
        colour = colour * (1 - in_verge[:, None]) + verge * in_verge[:, None]
        # Lane markings: solid lines at the road edges, dashed lines between lanes (3 m on, 6 off).
        paint = np.zeros_like(gx)
        for edge in (road_left + 0.3, road_right - 0.3):
            paint = np.maximum(paint, filtered_band(gx, edge - 0.07, edge + 0.07, across))
        dashes = filtered_square_wave(gz, 9.0, 1.0 / 3.0, along)
        for line in scene.lane_lines:
            paint = np.maximum(paint, filtered_band(gx, line - 0.07, line + 0.07, across) * dashes)
        colour = _mix(colour, [0.92, 0.92, 0.88], paint)
        # Kerb: a bright band at each sidewalk's road edge.
        kerb = filtered_band(gx, road_left - 0.2, road_left, across) + filtered_band(
            gx, road_right, road_right + 0.2, across)
        colour = _mix(colour, [0.75, 0.74, 0.70], kerb)
        # Shadows under vehicles, a little larger than their footprints.
        shadow = np.zeros_like(gx)
        for fx0, fx1, fz0, fz1 in scene.vehicle_footprints:
            shadow = np.maximum(shadow, filtered_band(gx, fx0 - 0.15, fx1 + 0.15, across)
                                * filtered_band(gz, fz0 - 0.3, fz1 + 0.2, along))
        image[ground] = colour * (1 - 0.6 * shadow)[:, None] * scene.face_shade[2]

    # Backdrop hills: textured in (x, y) on the far plane.
    backdrop = hits.surface == BACKDROP
    if backdrop.any():
        bx, by, bz = x[backdrop], y[backdrop], z[backdrop]
        texture = band_limited_noise(bx, by, bz * pixel, seed + 5, 40.0, octaves=9)
        image[backdrop] = scene.colours["hill"] * (1 + 0.6 * texture)[:, None]

    boxes = hits.surface >= FIRST_BOX
    if boxes.any():
        image[boxes] = _shade_boxes(scene, hits, boxes, x, y, z, pixel, rig_x, seed)

    # Haze towards the horizon colour with distance (the sky itself is left as it is).
    seen = ~sky
    survive = np.exp(-z[seen] / scene.visibility)[:, None]
    image[seen] = image[seen] * survive + scene.colours["sky_horizon"] * (1 - survive)
    return np.clip(image, 0.0, 1.0)


def _shade_boxes(scene: Scene, hits: RayHits, boxes, x, y, z, pixel, rig_x, seed):
    """Colours of the box hits: facades with windows, trees, vehicle bodies, glass, bikes."""
    index = hits.surface[boxes] - FIRST_BOX
    bx, by, bz = x[boxes], y[boxes], z[boxes]
    axis, sign = hits.axis[boxes], hits.sign[boxes]
    ground_y = scene.camera_height
    # Face coordinates (s horizontal, t vertical or second) and footprint, per face orientation.
    s = np.where(axis == 0, bz, bx)
    t = np.where(axis == 1, bz, by)
    distance_to_face = np.where(axis == 0, np.abs(bx - rig_x), np.where(axis == 1, np.abs(by), bz))
    stretch = np.clip(bz / np.maximum(distance_to_face, 1e-3), 1.0, 30.0)
    footprint = bz * pixel * stretch
    face_shade = scene.face_shade[2 * axis + (sign > 0)]
    box = scene.boxes[index]
    material = scene.box_material[index]
    base = scene.box_colour[index]
    colour = np.zeros((index.size, 3))
    # Each box gets its own texture offset so neighbouring boxes do not share a pattern.
    s_local, t_local = s + 37.0 * index, t + 11.0 * index

    for kind in (BUILDING, WALL, TRUNK, FOLIAGE):
        m = material == kind
        if not m.any():
            continue
        fp = footprint[m]
        if kind == FOLIAGE:
            leaves = band_limited_noise(s_local[m], t_local[m], fp, seed + 10, 1.2)
            colour[m] = base[m] * (1 + 0.8 * leaves)[:, None]
            continue
        grain = band_limited_noise(s_local[m], t_local[m], fp, seed + 11 + kind, 2.0, octaves=8)
        colour[m] = base[m] * (1 + 0.45 * grain)[:, None]
        if kind == BUILDING:
            # Windows: a grid from 2.5 m above the ground, per floor of 3 m, every 3 m.
            height_above = ground_y - by[m]
            lit = filtered_square_wave(s_local[m], 3.0, 0.5, fp) * filtered_square_wave(
                height_above - 0.7, 3.0, 0.5, fp)
            lit = lit * (height_above > 2.5) * (axis[m] != 1)
            glass = np.array([0.18, 0.22, 0.28]) * (1 + 0.4 * grain)[:, None]
            colour[m] = colour[m] * (1 - lit[:, None]) + glass * lit[:, None]
        if kind == WALL:
            bricks = filtered_square_wave(s_local[m], 0.5, 0.9, fp) * filtered_square_wave(t[m], 0.25, 0.85, fp)
            colour[m] *= (0.75 + 0.25 * bricks)[:, None]

    vehicle_parts = np.isin(material, (BODY, GLASS, BIKE))
    if vehicle_parts.any():
        colour[vehicle_parts] = _shade_vehicles(scene, index[vehicle_parts], material[vehicle_parts],
                                                box[vehicle_parts], bx[vehicle_parts], by[vehicle_parts],
                                                bz[vehicle_parts], axis[vehicle_parts],
                                                footprint[vehicle_parts], base[vehicle_parts], seed)
    return colour * face_shade[:, None]


def _shade_vehicles(scene: Scene, index, material, box, bx, by, bz, axis, footprint, base, seed):
    """Paint with fine grain, wheels on the sides, lights and a bumper on the ends, dark glass."""
    ground_y = scene.camera_height
    vehicle = scene.box_vehicle[index] - 1
    length_axis = scene.vehicle_length_axis[vehicle]
    facing = scene.vehicle_facing[vehicle]
    fx0, fx1, fz0, fz1 = scene.vehicle_footprints[vehicle].T
    along = np.where(length_axis == 2, bz, bx)  # coordinate along the vehicle's length
    start, end = np.where(length_axis == 2, fz0, fx0), np.where(length_axis == 2, fz1, fx1)
    across = np.where(length_axis == 2, bx, bz)
    across0, across1 = np.where(length_axis == 2, fx0, fz0), np.where(length_axis == 2, fx1, fz1)
    side_face = axis == np.where(length_axis == 2, 0, 2)
    end_face = axis == length_axis
    height_above = ground_y - by
    grain = band_limited_noise(along + 13.0 * vehicle, by, footprint, seed + 20, 1.0, octaves=6)
    colour = base * (1 + 0.15 * grain)[:, None]

    glass = material == GLASS
    if glass.any():
        # Dark tinted glass with pillars in the paint colour at the box edges.
        bs = box[glass]
        s_face = np.where(axis[glass] == 0, bz[glass], bx[glass])
        s0 = np.where(axis[glass] == 0, bs[:, 4], bs[:, 0])
        s1 = np.where(axis[glass] == 0, bs[:, 5], bs[:, 1])
        fp = footprint[glass]
        pane = filtered_band(s_face, s0 + 0.12, s1 - 0.12, fp) * filtered_band(
            by[glass], bs[:, 2] + 0.06, bs[:, 3] - 0.02, fp)
        tint = np.array([0.10, 0.13, 0.17]) * (1 + 0.5 * grain[glass])[:, None]
        reflection = 0.1 * np.clip((bs[:, 3] - by[glass]) / np.maximum(bs[:, 3] - bs[:, 2], 0.1), 0, 1)
        tint = tint + reflection[:, None]
        colour[glass] = colour[glass] * (1 - pane[:, None]) + tint * pane[:, None]

    body = (material == BODY) | (material == BIKE)
    # Wheels: two dark discs with grey hubs on the sides, at 18 % from each end.
    wheel_radius = np.where(material == BIKE, 0.33, 0.32)
    sides = body & side_face
    if sides.any():
        fp = footprint[sides]
        wheels = np.zeros(sides.sum())
        hubs = np.zeros(sides.sum())
        for share in (0.18, 0.82):
            centre = start[sides] + share * (end[sides] - start[sides])
            wheels = np.maximum(wheels, _disc(along[sides], height_above[sides], centre,
                                              wheel_radius[sides], wheel_radius[sides], fp))
            hubs = np.maximum(hubs, _disc(along[sides], height_above[sides], centre,
                                          wheel_radius[sides], 0.4 * wheel_radius[sides], fp))
        sill = filtered_band(height_above[sides], 0.0, 0.35, fp) * (material[sides] == BODY)
        c = _mix(colour[sides], [0.12, 0.12, 0.12], np.maximum(sill * 0.6, 0))
        c = _mix(c, [0.04, 0.04, 0.04], wheels)
        colour[sides] = _mix(c, [0.55, 0.55, 0.55], hubs)
    # Ends: a dark bumper, tyres at the bottom corners, tail lights (red) or head lights.
    ends = body & end_face & (material == BODY)
    if ends.any():
        fp = footprint[ends]
        a, a0, a1 = across[ends], across0[ends], across1[ends]
        h = height_above[ends]
        top = ground_y - box[ends, 2]
        bumper = filtered_band(h, 0.2, 0.42, fp)
        tyres = filtered_band(h, 0.0, 0.2, fp)
        light_band = filtered_band(h, top - 0.3, top - 0.12, fp)
        lamps = light_band * (filtered_band(a, a0 + 0.08, a0 + 0.38, fp) + filtered_band(a, a1 - 0.38, a1 - 0.08, fp))
        lamp_colour = np.where((facing[ends] > 0)[:, None], [[0.85, 0.08, 0.05]], [[0.95, 0.92, 0.75]])
        plate = filtered_band(a, (a0 + a1) / 2 - 0.26, (a0 + a1) / 2 + 0.26, fp) * filtered_band(h, 0.45, 0.57, fp)
        c = _mix(colour[ends], [0.08, 0.08, 0.08], bumper)
        c = _mix(c, [0.03, 0.03, 0.03], tyres)
        c = c * (1 - lamps[:, None]) + lamp_colour * lamps[:, None]
        colour[ends] = _mix(c, [0.9, 0.9, 0.85], plate)
    return colour


# --- one stereo pair ------------------------------------------------------------------------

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


# --- ground truth and files -----------------------------------------------------------------

def scan_line_rows(config: SynthConfig, index: int) -> np.ndarray:
    """Rows carrying a LiDAR-like scan line in sparse mode: evenly spaced, a per-image phase."""
    step = 1.0 / config.sparse_density
    phase = np.random.default_rng([config.seed, index, 1]).uniform(0, step)
    rows = np.unique(np.floor(np.arange(phase, config.height, step)).astype(np.int64))
    return rows[rows < config.height]


def ground_truth(pair: RenderedPair, config: SynthConfig, index: int):
    """disp_occ, disp_noc (float px, 0 = none), obj_map (uint8) and the annotation instances."""
    has_depth = np.isfinite(pair.depth_left)
    disp_occ = np.where(has_depth, disparity_from_depth(np.where(has_depth, pair.depth_left, 1.0),
                                                        config.focal, config.baseline), 0.0)
    if config.sparse:
        keep = np.zeros(config.height, dtype=bool)
        keep[scan_line_rows(config, index)] = True
        disp_occ = np.where(keep[:, None], disp_occ, 0.0)
    disp_noc = np.where(pair.visible_in_right, disp_occ, 0.0)

    # Number visible vehicles 1..k in the order they were placed.
    obj_map = np.zeros(pair.vehicle_left.shape, dtype=np.uint8)
    instances = []
    for new_id, vehicle in enumerate(np.unique(pair.vehicle_left[pair.vehicle_left > 0]), start=1):
        mask = pair.vehicle_left == vehicle
        obj_map[mask] = new_id
        rows, cols = np.nonzero(mask)
        instances.append({
            "id": new_id,
            "class": pair.vehicle_classes[vehicle - 1],
            "box": [int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1],
        })
    return disp_occ, disp_noc, obj_map, instances


def write_example(out_dir, config: SynthConfig, index: int) -> None:
    """Render pair `index` and write its files in the KITTI 2015 training layout."""
    out_dir = Path(out_dir)
    pair = render_example(config, index)
    disp_occ, disp_noc, obj_map, instances = ground_truth(pair, config, index)
    name = image_id(index)
    write_image(out_dir / "image_2" / f"{name}.png", pair.left)
    write_image(out_dir / "image_3" / f"{name}.png", pair.right)
    write_disparity_png(out_dir / "disp_occ_0" / f"{name}.png", disp_occ)
    write_disparity_png(out_dir / "disp_noc_0" / f"{name}.png", disp_noc)
    write_label_png(out_dir / "obj_map" / f"{name}.png", obj_map)
    left_key, right_key = CALIB_KEYS["kitti2015"]
    write_calibration(out_dir / "calib_cam_to_cam" / f"{index:06d}.txt", config.calibration,
                      left_key, right_key, cx=config.cx, cy=config.cy)
    annotation = {"image_id": name, "height": config.height, "width": config.width,
                  "instances": instances}
    annotation_path = out_dir / "annotations" / f"{name}.json"
    annotation_path.parent.mkdir(parents=True, exist_ok=True)
    annotation_path.write_text(json.dumps(annotation, indent=2) + "\n")


def _write_example_job(job) -> int:
    out_dir, config, index = job
    write_example(out_dir, config, index)
    return index


# The top-level folders render_dataset writes; replace=True deletes nothing else.
RENDERED_FOLDERS = ("image_2", "image_3", "disp_occ_0", "disp_noc_0", "obj_map",
                    "calib_cam_to_cam", "annotations")


class OutputFolderError(UserError):
    """render_dataset's out_dir is a file, or a non-empty folder it may not replace."""


def _check_output_folder(out_dir: Path, replace: bool) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputFolderError(f"{out_dir}: is a file, not a folder; choose another --out")
    entries = sorted(path.name for path in out_dir.iterdir()) if out_dir.is_dir() else []
    if entries and not replace:
        raise OutputFolderError(
            f"{out_dir}: folder is not empty (it may hold another dataset); pass --replace "
            "(replace=True) to replace it whole, or choose an empty or new folder"
        )
    # --replace deletes the folder: only ever one that holds a rendered dataset and nothing else
    foreign = [name for name in entries if name not in RENDERED_FOLDERS]
    if foreign:
        raise OutputFolderError(
            f"{out_dir}: holds {', '.join(foreign[:3])}, which a rendered dataset does not; "
            "--replace only replaces a folder of a rendered dataset: delete it by hand or "
            "choose another folder"
        )


def render_dataset(out_dir, config: SynthConfig, progress: bool = True, workers: int = 1,
                   replace: bool = False) -> list[str]:
    """Render `config.num_images` pairs into out_dir (KITTI 2015 training layout); their ids.

    workers > 1 renders in that many processes; the files do not depend on it.

    A non-empty out_dir is refused (OutputFolderError) unless replace=True, so that two datasets
    are never mixed in one folder; replace=True deletes only a folder holding nothing but the
    RENDERED_FOLDERS. The set is rendered into a temporary sibling folder and only then renamed
    to out_dir; an old out_dir is moved aside just before and deleted only after the new one is
    in place. An interrupted render therefore leaves out_dir as it was.
    """
    if config.num_images < 1:
        raise ValueError(f"num_images must be >= 1, got {config.num_images}")
    if not 0 < config.sparse_density <= 1:
        raise ValueError(f"sparse_density must be in (0, 1], got {config.sparse_density}")
    if not 0 < config.horizon_fraction < 1:
        raise ValueError(f"horizon_fraction must be in (0, 1), got {config.horizon_fraction}")
    out_dir = Path(out_dir).absolute()  # "." has no name to build a sibling's from
    _check_output_folder(out_dir, replace)

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    rendering = out_dir.with_name(f".{out_dir.name}.rendering-{os.getpid()}")
    shutil.rmtree(rendering, ignore_errors=True)  # left by an earlier run of the same pid
    try:
        jobs = [(rendering, config, index) for index in range(config.num_images)]
        bar = tqdm(total=len(jobs), desc="synth", unit="pair", disable=not progress)
        if workers <= 1:
            for job in jobs:
                _write_example_job(job)
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                for _ in pool.map(_write_example_job, jobs, chunksize=4):
                    bar.update(1)
        bar.close()
    except BaseException:  # also Ctrl-C: never leave a half-rendered set behind
        shutil.rmtree(rendering, ignore_errors=True)
        raise

    # The new set is complete: swap it in, then delete the old one.
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out_dir, old)
        os.replace(rendering, out_dir)
        shutil.rmtree(old)
    else:
        os.replace(rendering, out_dir)
    return [image_id(i) for i in range(config.num_images)]
