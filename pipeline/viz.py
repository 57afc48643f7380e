"""Pictures of disparity, depth and their errors, and coloured point clouds.

- `colorize_disparity`: the KITTI devkit's disparity colour scale (black-blue-...-yellow-white
  from far to near); pixels without a value are black.
- `disparity_error_map`: KITTI-style error image. The error is first normalised by the D1 rule,
  e = min(|err| / 3 px, |err| / (5 % of d_gt)), so e > 1 is exactly a D1 outlier; e is then
  coloured in log2-spaced bands from dark blue (tiny) through yellow (e = 1) to dark red.
- `colorize_depth`: depth in metres through OpenCV's TURBO map, near = red, far = blue.
- `points_from_depth` and `write_ply`: a metric point cloud in the left camera's frame
  (x right, y down, z forward) with the left image's colours, as a binary little-endian PLY.

Every image function returns H x W x 3 uint8 RGB (write it with pipeline.io.write_image).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pipeline.metrics import D1_ABSOLUTE_THRESHOLD_PX, D1_RELATIVE_THRESHOLD
from pipeline.output_files import write_bytes

# KITTI devkit disparity colour scale: control colours (RGB in 0..1) and the relative width
# of the segment that follows each one; the value runs 0 (far) .. 1 (near).
_KITTI_DISPARITY_COLOURS = np.array([
    [0, 0, 0], [0, 0, 1], [1, 0, 0], [1, 0, 1], [0, 1, 0], [0, 1, 1], [1, 1, 0], [1, 1, 1],
], dtype=np.float64)
_KITTI_DISPARITY_WIDTHS = np.array([114, 185, 114, 174, 114, 185, 114], dtype=np.float64)

# Error bands of the normalised error e (upper bounds; the last band is open) and their RGB
# colours, blue = good to red = bad; e = 1 is the D1 outlier threshold.
ERROR_BAND_UPPER = np.array([1 / 16, 1 / 8, 1 / 4, 1 / 2, 1, 2, 4, 8, 16, np.inf])
ERROR_BAND_COLOURS = np.array([
    [49, 54, 149], [69, 117, 180], [116, 173, 209], [171, 217, 233], [224, 243, 248],
    [254, 224, 144], [253, 174, 97], [244, 109, 67], [215, 48, 39], [165, 0, 38],
], dtype=np.uint8)


def colorize_disparity(disparity: np.ndarray, max_disparity: float | None = None) -> np.ndarray:
    """KITTI-coloured disparity; values <= 0 or non-finite are black.

    max_disparity fixes the scale (use the ground truth's maximum to compare a prediction with
    its ground truth); by default the map's own maximum.
    """
    disparity = np.asarray(disparity, dtype=np.float64)
    valid = np.isfinite(disparity) & (disparity > 0)
    if max_disparity is None:
        max_disparity = float(disparity[valid].max()) if valid.any() else 1.0
    value = np.clip(np.where(valid, disparity, 0.0) / max(max_disparity, 1e-6), 0.0, 1.0)

    # piecewise-linear interpolation between the control colours at their cumulative positions
    positions = np.concatenate([[0.0], np.cumsum(_KITTI_DISPARITY_WIDTHS)])
    positions /= positions[-1]
    rgb = np.stack(
        [np.interp(value, positions, _KITTI_DISPARITY_COLOURS[:, c]) for c in range(3)], axis=-1
    )
    rgb[~valid] = 0.0
    return np.round(rgb * 255.0).astype(np.uint8)


def normalised_disparity_error(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """min(|err| / 3 px, |err| / (0.05 * d_gt)): > 1 exactly where KITTI's D1 counts an outlier."""
    error = np.abs(np.asarray(pred, dtype=np.float64) - np.asarray(gt, dtype=np.float64))
    relative_bound = D1_RELATIVE_THRESHOLD * np.maximum(np.asarray(gt, dtype=np.float64), 1e-6)
    return np.minimum(error / D1_ABSOLUTE_THRESHOLD_PX, error / relative_bound)


def disparity_error_map(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None
                        ) -> np.ndarray:
    """KITTI-style log-colour error bands on ground-truth pixels; black without ground truth."""
    gt = np.asarray(gt, dtype=np.float64)
    if valid is None:
        valid = gt > 0
    valid = np.asarray(valid, dtype=bool) & (gt > 0) & np.isfinite(gt)
    pred = np.nan_to_num(np.asarray(pred, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    error = normalised_disparity_error(pred, gt)
    band = np.searchsorted(ERROR_BAND_UPPER, error, side="right")
    band = np.minimum(band, len(ERROR_BAND_COLOURS) - 1)
    rgb = ERROR_BAND_COLOURS[band]
    rgb[~valid] = 0
    return rgb


def colorize_depth(depth: np.ndarray, max_depth: float = 80.0) -> np.ndarray:
    """Depth (m) through the TURBO map, 0 m = red to max_depth = blue; invalid (<= 0) black."""
    depth = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    scaled = np.clip(np.where(valid, depth, 0.0) / max_depth, 0.0, 1.0)
    # TURBO runs blue (0) to red (255): invert so near is red
    indices = np.round((1.0 - scaled) * 255.0).astype(np.uint8)
    bgr = cv2.applyColorMap(indices, cv2.COLORMAP_TURBO)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    rgb[~valid] = 0
    return rgb


def points_from_depth(depth: np.ndarray, rgb: np.ndarray, focal: float, cx: float, cy: float,
                      max_depth: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Back-project every pixel with a finite depth > 0 (and <= max_depth): (N, 3) float32
    points X = (u - cx) Z / f, Y = (v - cy) Z / f, Z in metres, and their (N, 3) uint8 colours."""
    depth = np.asarray(depth, dtype=np.float64)
    if rgb.shape[:2] != depth.shape:
        raise ValueError(f"colour image {rgb.shape[:2]} and depth map {depth.shape} differ in size")
    keep = np.isfinite(depth) & (depth > 0)
    if max_depth is not None:
        keep &= depth <= max_depth
    rows, cols = np.nonzero(keep)
    z = depth[rows, cols]
    x = (cols - cx) * z / focal
    y = (rows - cy) * z / focal
    points = np.stack([x, y, z], axis=1).astype(np.float32)
    return points, np.asarray(rgb)[rows, cols].astype(np.uint8)


def encode_ply(points: np.ndarray, colors: np.ndarray) -> bytes:
    """The bytes of a binary little-endian PLY with float x, y, z and uchar red, green, blue
    per vertex."""
    points = np.asarray(points, dtype=np.float32)
    colors = np.asarray(colors, dtype=np.uint8)
    if points.ndim != 2 or points.shape[1] != 3 or colors.shape != points.shape:
        raise ValueError(f"need (N, 3) points and (N, 3) colours, got {points.shape} and {colors.shape}")
    vertex = np.empty(len(points), dtype=[
        ("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
    ])
    vertex["x"], vertex["y"], vertex["z"] = points[:, 0], points[:, 1], points[:, 2]
    vertex["red"], vertex["green"], vertex["blue"] = colors[:, 0], colors[:, 1], colors[:, 2]
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(points)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        "end_header\n"
    )
    return header.encode("ascii") + vertex.tobytes()


def write_ply(path, points: np.ndarray, colors: np.ndarray) -> None:
    """Write the point cloud as `encode_ply` gives it (through pipeline.output_files)."""
    write_bytes(path, encode_ply(points, colors))


def read_ply(path) -> tuple[np.ndarray, np.ndarray]:
    """Read back a PLY written by `write_ply`: (N, 3) float32 points, (N, 3) uint8 colours."""
    data = Path(path).read_bytes()
    marker = b"end_header\n"
    end = data.find(marker)
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path}: not a PLY file written by pipeline.viz.write_ply")
    header = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise ValueError(f"{path}: only binary little-endian PLY files are read")
    count = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    vertex = np.frombuffer(data[end + len(marker):], count=count, dtype=[
        ("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
    ])
    points = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1)
    colors = np.stack([vertex["red"], vertex["green"], vertex["blue"]], axis=1)
    return points, colors
