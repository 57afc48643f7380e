"""What vehicles look like: class shares and sizes, paint colours, the boxes one is built of."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.classes import VEHICLE_CLASSES
from pipeline.datasets.synthetic.scene import BIKE, BODY, GLASS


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

# Paint colours (RGB 0..1): cars are white, black, silver, red, blue, ...
VEHICLE_PAINTS = np.array([
    [0.92, 0.92, 0.90], [0.08, 0.08, 0.09], [0.62, 0.64, 0.66], [0.70, 0.08, 0.07],
    [0.10, 0.22, 0.60], [0.05, 0.30, 0.18], [0.85, 0.70, 0.10], [0.45, 0.10, 0.35],
    [0.90, 0.40, 0.05], [0.30, 0.30, 0.34],
])


def vehicle_parts(cls: str, x0, x1, z0, z1, height, ground_y, length_axis):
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

