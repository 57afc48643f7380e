"""Shading: the linear RGB colour of every ray hit, a function of the world point only.

Sky, ground (road, sidewalks, verge, markings, shadows), backdrop hills and boxes (facades,
walls, trees, vehicles) each have their own step; haze is applied last to all but the sky.
"""

from __future__ import annotations

import numpy as np

from pipeline.datasets.synthetic.ray_casting import RayHits
from pipeline.datasets.synthetic.scene import (
    BACKDROP,
    BIKE,
    BODY,
    BUILDING,
    FIRST_BOX,
    FOLIAGE,
    GLASS,
    GROUND,
    SKY,
    TRUNK,
    WALL,
    Scene,
)
from pipeline.datasets.synthetic.synth_config import SynthConfig
from pipeline.datasets.synthetic.texture import (
    band_limited_noise,
    filtered_band,
    filtered_disc,
    filtered_square_wave,
)


def shade(scene: Scene, config: SynthConfig, hits: RayHits, origin_x: float, columns: np.ndarray):
    """Linear RGB in [0, 1] (H x W x 3) for each hit, a function of the world point only."""
    height, width = columns.shape
    dx = (columns - config.cx) / config.focal
    dy = ((np.arange(height, dtype=np.float64) - config.cy) / config.focal)[:, None] * np.ones((1, width))
    image = np.zeros((height, width, 3))
    seed = scene.texture_seed
    pixel = 1.0 / config.focal  # angular size of a pixel (rad)
    rig_x = config.baseline / 2  # footprints use the rig centre so both views agree exactly

    sky = hits.surface == SKY
    if sky.any():
        image[sky] = _shade_sky(scene, dx[sky], dy[sky], pixel, seed)

    depth = np.where(np.isfinite(hits.depth), hits.depth, 0.0)
    x = origin_x + dx * depth  # world point of every hit
    y = dy * depth
    z = depth

    ground = hits.surface == GROUND
    if ground.any():
        image[ground] = _shade_ground(scene, x[ground], z[ground], pixel, seed)

    backdrop = hits.surface == BACKDROP
    if backdrop.any():
        image[backdrop] = _shade_backdrop(scene, x[backdrop], y[backdrop], z[backdrop], pixel, seed)

    boxes = hits.surface >= FIRST_BOX
    if boxes.any():
        image[boxes] = _shade_boxes(scene, hits, boxes, x, y, z, pixel, rig_x, seed)

    # Haze towards the horizon colour with distance (the sky itself is left as it is).
    seen = ~sky
    survive = np.exp(-z[seen] / scene.visibility)[:, None]
    image[seen] = image[seen] * survive + scene.colours["sky_horizon"] * (1 - survive)
    return np.clip(image, 0.0, 1.0)


def _shade_sky(scene: Scene, dx, dy, pixel, seed):
    """Sky: a gradient and faint clouds in direction coordinates (infinitely far: no disparity)."""
    up = np.clip(-dy * 3.0, 0.0, 1.0)[:, None]
    colour = scene.colours["sky_horizon"] * (1 - up) + scene.colours["sky_top"] * up
    clouds = band_limited_noise(dx * 8.0, dy * 24.0, np.full(up.shape[0], pixel * 8.0),
                                seed + 1, 1.5, octaves=4)
    return colour + 0.12 * np.clip(clouds, 0, 1)[:, None]


def _shade_ground(scene: Scene, gx, gz, pixel, seed):
    """Ground: road with lane markings and vehicle shadows, sidewalks with tiles, a grass verge."""
    ground_y = scene.camera_height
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
    return colour * (1 - 0.6 * shadow)[:, None] * scene.face_shade[2]


def _shade_backdrop(scene: Scene, bx, by, bz, pixel, seed):
    """Backdrop hills: textured in (x, y) on the far plane."""
    texture = band_limited_noise(bx, by, bz * pixel, seed + 5, 40.0, octaves=9)
    return scene.colours["hill"] * (1 + 0.6 * texture)[:, None]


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
            wheels = np.maximum(wheels, filtered_disc(along[sides], height_above[sides], centre,
                                                      wheel_radius[sides], wheel_radius[sides], fp))
            hubs = np.maximum(hubs, filtered_disc(along[sides], height_above[sides], centre,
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


def _mix(base, colour, amount):
    """`base` blended towards `colour` by `amount` (0..1 per row)."""
    return base * (1 - amount[:, None]) + np.asarray(colour) * amount[:, None]
