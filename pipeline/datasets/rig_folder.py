"""Reader for a folder of your own rig's rectified stereo pairs: the smallest layout there is.

    <root>/calibration.json        {"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "baseline": B}
    <root>/left/<name>.png|.jpg    rectified left images
    <root>/right/<name>.png|.jpg   rectified right images, the same file names
    <root>/disparity/<name>.png    optional: uint16, disparity = value / 256 (KITTI's format),
                                   0 = no ground truth; or <name>.pfm, float disparity in px
    <root>/foreground/<name>.png   optional: single-channel vehicle mask, nonzero = vehicle

The image id is the file name without the extension. One calibration serves every pair: K is
the rectified left camera's 3x3 intrinsic matrix (f = K[0][0], in px) and `baseline` the
distance between the two camera centres in metres; other keys are ignored.

Ground truth may be sparse, as LiDAR points projected into the left image are: every pixel
without a value is 0 and counts as no ground truth, so nothing else is needed. Without
`disparity/` a sample has no valid pixel: prediction and masks work, training and scoring need
ground truth. Without `foreground/`, `foreground` is None and fg/bg figures come from a mask
cache instead (`lrstereo masks --images <root>/left`). Where a folder exists, every image must
have its file in it (an all-zero disparity PNG for a frame without any LiDAR return).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from pipeline.datasets import base  # the checks every reader shares
from pipeline.datasets.sample import StereoSample
from pipeline.geometry import StereoCalibration
from pipeline.io import (
    KITTI_DISPARITY_SCALE,
    DataFormatError,
    read_disparity_png,
    read_label_png,
    read_pfm,
)

CALIBRATION_FILE = "calibration.json"
LEFT_DIR, RIGHT_DIR = "left", "right"
DISPARITY_DIR, FOREGROUND_DIR = "disparity", "foreground"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
DISPARITY_SUFFIXES = (".png", ".pfm")
CALIBRATION_EXAMPLE = '{"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "baseline": B_in_metres}'


def _is_number(value) -> bool:
    # JSON true/false arrive as bool, which Python counts as an int.
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def read_rig_calibration(path) -> StereoCalibration:
    """f = K[0][0] and the baseline (m) of calibration.json; DataFormatError naming the defect."""
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(path, f"calibration file not found: write {CALIBRATION_EXAMPLE} "
                                    "(the rectified left camera's K, the baseline in metres)")
    try:
        calibration = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        problem = f"not valid JSON ({error}): write {CALIBRATION_EXAMPLE}"
        raise DataFormatError(path, problem) from None
    if not isinstance(calibration, dict) or not {"K", "baseline"} <= set(calibration):
        have = sorted(calibration) if isinstance(calibration, dict) else type(calibration).__name__
        raise DataFormatError(path, f"needs the keys 'K' and 'baseline' (have: {have}): write "
                                    f"{CALIBRATION_EXAMPLE}")

    matrix = calibration["K"]
    is_3x3 = (isinstance(matrix, list) and len(matrix) == 3
              and all(isinstance(row, list) and len(row) == 3 for row in matrix))
    if not is_3x3 or not all(_is_number(value) for row in matrix for value in row):
        raise DataFormatError(path, f"'K' must be a 3x3 matrix of numbers, [[fx, 0, cx], [0, fy, "
                                    f"cy], [0, 0, 1]], got {json.dumps(matrix)}")
    if not all(math.isfinite(value) for row in matrix for value in row):
        raise DataFormatError(path, f"'K' holds a value that is not finite: {json.dumps(matrix)}")
    focal = float(matrix[0][0])
    if focal <= 0:
        raise DataFormatError(path, f"'K'[0][0] (fx, the focal length in px) is {focal}, expected "
                                    "a value > 0")

    baseline = calibration["baseline"]
    if not (_is_number(baseline) and math.isfinite(baseline) and baseline > 0):
        raise DataFormatError(
            path, f"'baseline' is {json.dumps(baseline)}, expected a finite number > 0: the "
            "distance between the camera centres in metres (from a right projection matrix P, "
            "B = -P[0][3] / fx)"
        )
    return StereoCalibration(focal=focal, baseline=float(baseline))


def _files_by_id(folder: Path, suffixes: tuple[str, ...]) -> dict[str, Path]:
    """Image id (file stem) -> file of every file with one of `suffixes` directly in `folder`."""
    files: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        if not (path.is_file() and path.suffix.lower() in suffixes):
            continue
        if path.stem in files:
            raise DataFormatError(path, f"{files[path.stem].name} and {path.name} would both be "
                                        f"image {path.stem!r}: keep one")
        files[path.stem] = path
    return files


class RigFolderReader(base.StereoReader):
    """A rig folder (see the module docstring) as a sequence of `StereoSample`.

    ids / split_file: serve these image ids (in this order) instead of every left image sorted.
    """

    def __init__(self, root, ids=None, split_file=None):
        root = base.require_root(
            root, f"the rig folder (holding {CALIBRATION_FILE}, {LEFT_DIR}/ and {RIGHT_DIR}/)"
        )
        self.calibration_path = root / CALIBRATION_FILE
        self.calibration = read_rig_calibration(self.calibration_path)
        self.left_dir = base.require_dir(root / LEFT_DIR, "rectified left images <name>.png")
        self.right_dir = base.require_dir(root / RIGHT_DIR, "rectified right images, named as "
                                                            "the left ones")
        self.disparity_dir = root / DISPARITY_DIR if (root / DISPARITY_DIR).is_dir() else None
        self.foreground_dir = root / FOREGROUND_DIR if (root / FOREGROUND_DIR).is_dir() else None

        self._left_paths = _files_by_id(self.left_dir, IMAGE_SUFFIXES)
        ids = base.select_ids(list(self._left_paths), root, ids=ids, split_file=split_file)
        super().__init__(root, ids)

        # Find a partial copy now, not hours into training.
        base.require_files((self._right_path(i) for i in self.ids),
                           f"right image (the left image's file name in {RIGHT_DIR}/)")
        self._disparity_paths: dict[str, Path] = {}
        if self.disparity_dir is not None:
            found = _files_by_id(self.disparity_dir, DISPARITY_SUFFIXES)
            base.require_files(
                (found.get(i, self.disparity_dir / f"{i}.png") for i in self.ids),
                "disparity map (<name>.png, uint16 disparity x 256, or <name>.pfm; an all-zero "
                "PNG for a frame without ground truth)",
            )
            self._disparity_paths = {i: found[i] for i in self.ids}
        if self.foreground_dir is not None:
            base.require_files((self._foreground_path(i) for i in self.ids),
                               f"vehicle mask (or remove {FOREGROUND_DIR}/)")

    def left_path(self, image_id: str) -> Path:
        return self._left_paths[image_id]

    def _right_path(self, image_id: str) -> Path:
        return self.right_dir / self.left_path(image_id).name

    def _foreground_path(self, image_id: str) -> Path:
        return self.foreground_dir / f"{image_id}.png"

    def files(self, image_id: str) -> list[Path]:
        paths = [self.left_path(image_id), self._right_path(image_id), self.calibration_path]
        if self.disparity_dir is not None:
            paths.append(self._disparity_paths[image_id])
        if self.foreground_dir is not None:
            paths.append(self._foreground_path(image_id))
        return paths

    def _disparity(self, image_id: str, left: np.ndarray, left_path: Path) -> np.ndarray:
        """The disparity map in px (0 = no ground truth); all 0 without a disparity folder."""
        if self.disparity_dir is None:
            return np.zeros(left.shape[:2], dtype=np.float32)
        path = self._disparity_paths[image_id]
        if path.suffix.lower() == ".pfm":
            disparity = read_pfm(path)
            if disparity.ndim != 2:
                raise DataFormatError(path, f"disparity PFM must be greyscale ('Pf'), got shape "
                                            f"{disparity.shape}")
        else:
            disparity = read_disparity_png(path, scale=KITTI_DISPARITY_SCALE)
        base.check_same_size(left, left_path, disparity, path)
        return disparity

    def load(self, image_id: str) -> StereoSample:
        left_path = self.left_path(image_id)
        left, right = base.read_stereo_pair(left_path, self._right_path(image_id))
        disparity, valid = base.disparity_and_valid(self._disparity(image_id, left, left_path))

        foreground = None
        if self.foreground_dir is not None:
            mask_path = self._foreground_path(image_id)
            mask = read_label_png(mask_path)
            base.check_same_size(left, left_path, mask, mask_path)
            foreground = mask > 0

        return StereoSample(
            image_id=image_id, left=left, right=right, disparity=disparity, valid=valid,
            focal=self.calibration.focal, baseline=self.calibration.baseline,
            foreground=foreground,
        )
