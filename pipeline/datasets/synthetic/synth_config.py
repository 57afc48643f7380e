"""SynthConfig: what the synthetic benchmark renders (rig, scene statistics, ground truth)."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.geometry import StereoCalibration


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

