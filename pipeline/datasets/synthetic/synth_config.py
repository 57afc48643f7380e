"""SynthConfig: what the synthetic benchmark renders (rig, scene statistics, ground truth)."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

from pipeline.errors import UserError
from pipeline.geometry import StereoCalibration

# The object map stores one uint8 value per visible vehicle, 0 meaning none.
MAX_VEHICLES_PER_IMAGE = 255


class SynthConfigError(UserError, ValueError):
    """A SynthConfig value no dataset can be rendered with; `field` names it, `problem` says
    what it must be (the faces word the name: `--focal`, `synth.focal`)."""

    def __init__(self, field: str, problem: str):
        self.field = field
        self.problem = problem
        super().__init__(f"{field} {problem}")


@dataclass(frozen=True)
class SynthConfig:
    """What to render. Lengths in metres, focal length in pixels.

    Every value is checked when the config is made (SynthConfigError naming the field), so
    `lrstereo synth` and the synth stage refuse the same settings before any work.
    """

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

    def __post_init__(self):
        _require_integer("num_images", self.num_images, minimum=1)
        _require_integer("seed", self.seed, minimum=0)  # numpy seeds are non-negative
        _require_integer("height", self.height, minimum=1, unit=" px")
        _require_integer("width", self.width, minimum=1, unit=" px")
        _require_number("focal", self.focal, above=0.0, unit=" px")
        _require_number("baseline", self.baseline, above=0.0, unit=" m")  # d = f * B / Z > 0
        _require_number("camera_height", self.camera_height, above=0.0, unit=" m")
        _require_number("horizon_fraction", self.horizon_fraction, above=0.0, below=1.0)
        if not isinstance(self.sparse, bool):
            raise SynthConfigError("sparse", f"must be true or false, got {self.sparse!r}")
        _require_number("sparse_density", self.sparse_density, above=0.0, at_most=1.0)
        _require_pair("vehicle_count", self.vehicle_count)
        low, high = self.vehicle_count
        _require_integer("vehicle_count", low, minimum=0)
        _require_integer("vehicle_count", high, minimum=low, maximum=MAX_VEHICLES_PER_IMAGE)
        _require_number("near_vehicle_share", self.near_vehicle_share, at_least=0.0,
                        at_most=1.0)
        _require_number("min_vehicle_distance", self.min_vehicle_distance, above=0.0, unit=" m")
        _require_number("max_vehicle_distance", self.max_vehicle_distance,
                        above=self.min_vehicle_distance, unit=" m")
        _require_pair("backdrop_distance", self.backdrop_distance)
        near, far = self.backdrop_distance
        _require_number("backdrop_distance", near, above=0.0, unit=" m")
        _require_number("backdrop_distance", far, at_least=near, unit=" m")
        _require_number("sensor_noise", self.sensor_noise, at_least=0.0)

    @property
    def calibration(self) -> StereoCalibration:
        return StereoCalibration(focal=self.focal, baseline=self.baseline)

    @property
    def cx(self) -> float:
        return self.width / 2.0

    @property
    def cy(self) -> float:
        return self.horizon_fraction * self.height


# --- the checks -----------------------------------------------------------------------------

def _is_integer(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _require_integer(field: str, value, minimum: int, maximum: int | None = None,
                     unit: str = "") -> None:
    if maximum is None:
        wanted = f"a whole number >= {minimum}{unit}"
    else:
        wanted = f"a whole number from {minimum} to {maximum}{unit}"
    if not (_is_integer(value) and value >= minimum and (maximum is None or value <= maximum)):
        raise SynthConfigError(field, f"must be {wanted}, got {value!r}")


def _require_number(field: str, value, above: float | None = None, below: float | None = None,
                    at_least: float | None = None, at_most: float | None = None,
                    unit: str = "") -> None:
    bounds = []
    if above is not None:
        bounds.append(f"> {above:g}")
    if at_least is not None:
        bounds.append(f">= {at_least:g}")
    if below is not None:
        bounds.append(f"< {below:g}")
    if at_most is not None:
        bounds.append(f"<= {at_most:g}")
    is_number = isinstance(value, numbers.Real) and not isinstance(value, bool)
    usable = is_number and math.isfinite(value) and all((
        above is None or value > above, at_least is None or value >= at_least,
        below is None or value < below, at_most is None or value <= at_most))
    if not usable:
        raise SynthConfigError(field, f"must be a finite number {' and '.join(bounds)}{unit}, "
                                      f"got {value!r}")


def _require_pair(field: str, value) -> None:
    if not (isinstance(value, (tuple, list)) and len(value) == 2):
        raise SynthConfigError(field, f"must be a pair [low, high], got {value!r}")
