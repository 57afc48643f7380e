"""Readers for the KITTI 2015 and KITTI 2012 stereo training layouts.

The root is the `training/` folder (the one holding the left-image folder):

    KITTI 2015 training/                      KITTI 2012 training/
      image_2/NNNNNN_10.png   left              colored_0/NNNNNN_10.png   left
      image_3/NNNNNN_10.png   right             colored_1/NNNNNN_10.png   right
      disp_occ_0/NNNNNN_10.png  all pixels      disp_occ/NNNNNN_10.png    all pixels
      disp_noc_0/NNNNNN_10.png  non-occluded    disp_noc/NNNNNN_10.png    non-occluded
      obj_map/NNNNNN_10.png   0 = background    (no object map)
      calib_cam_to_cam/NNNNNN.txt  P_rect_02/03 calib/NNNNNN.txt  P2/P3

Disparity PNGs are uint16, disparity = value / 256, 0 = no ground truth. Only the `_10` frames
have ground truth (the `_11` frames are the next time step, used for scene flow), so image ids
are the `NNNNNN_10` stems. The object map is optional: without the folder, `foreground` is None.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.datasets import base  # the checks every reader shares
from pipeline.datasets.sample import StereoSample
from pipeline.io import (
    CALIB_KEYS,
    KITTI_DISPARITY_SCALE,
    read_calibration,
    read_disparity_png,
    read_label_png,
)

# Frames with ground truth end in this suffix; the calibration file is named by the frame number.
GROUND_TRUTH_FRAME_SUFFIX = "_10"


@dataclass(frozen=True)
class KittiLayout:
    """Folder names of one KITTI benchmark's training layout."""

    name: str
    left_dir: str
    right_dir: str
    disparity_occ_dir: str
    disparity_noc_dir: str
    calib_dir: str
    object_map_dir: str | None


KITTI2015_LAYOUT = KittiLayout(
    name="kitti2015", left_dir="image_2", right_dir="image_3", disparity_occ_dir="disp_occ_0",
    disparity_noc_dir="disp_noc_0", calib_dir="calib_cam_to_cam", object_map_dir="obj_map",
)
KITTI2012_LAYOUT = KittiLayout(
    name="kitti2012", left_dir="colored_0", right_dir="colored_1", disparity_occ_dir="disp_occ",
    disparity_noc_dir="disp_noc", calib_dir="calib", object_map_dir=None,
)


class KittiReader(base.StereoReader):
    """A KITTI stereo training folder as a sequence of `StereoSample`.

    occluded: True reads the disparity of all pixels (disp_occ*), False the non-occluded only.
    ids / split_file: serve these image ids (in this order) instead of all `_10` frames sorted.
    """

    layout: KittiLayout

    def __init__(self, root, occluded: bool = True, ids=None, split_file=None):
        layout = self.layout
        root = base.require_root(
            root, f"the {layout.name} 'training/' folder (holding {layout.left_dir}/)"
        )
        self.left_dir = base.require_dir(root / layout.left_dir, "left images NNNNNN_10.png")
        self.right_dir = base.require_dir(root / layout.right_dir, "right images NNNNNN_10.png")
        disparity_name = layout.disparity_occ_dir if occluded else layout.disparity_noc_dir
        self.disparity_dir = base.require_dir(root / disparity_name, "uint16 disparity PNGs")
        self.calib_dir = base.require_dir(root / layout.calib_dir, "calibration files NNNNNN.txt")
        self.object_map_dir = None
        if layout.object_map_dir is not None and (root / layout.object_map_dir).is_dir():
            self.object_map_dir = root / layout.object_map_dir

        available = [
            path.stem for path in self.left_dir.glob(f"*{GROUND_TRUTH_FRAME_SUFFIX}.png")
        ]
        super().__init__(root, base.select_ids(available, root, ids=ids, split_file=split_file))

        # Find a partial download now, not hours into training.
        base.require_files((self.right_dir / f"{i}.png" for i in self.ids), "right image")
        base.require_files((self.disparity_dir / f"{i}.png" for i in self.ids), "disparity PNG")
        base.require_files((self.calib_path(i) for i in self.ids), "calibration file")
        if self.object_map_dir is not None:
            base.require_files((self.object_map_dir / f"{i}.png" for i in self.ids), "object map")

    def left_path(self, image_id: str) -> Path:
        return self.left_dir / f"{image_id}.png"

    def calib_path(self, image_id: str) -> Path:
        frame = image_id.split("_")[0]
        return self.calib_dir / f"{frame}.txt"

    def files(self, image_id: str) -> list[Path]:
        paths = [self.left_path(image_id), self.right_dir / f"{image_id}.png",
                 self.disparity_dir / f"{image_id}.png", self.calib_path(image_id)]
        if self.object_map_dir is not None:
            paths.append(self.object_map_dir / f"{image_id}.png")
        return paths

    def load(self, image_id: str) -> StereoSample:
        left_path, right_path, disparity_path = self.files(image_id)[:3]

        left, right = base.read_stereo_pair(left_path, right_path)
        disparity = read_disparity_png(disparity_path, scale=KITTI_DISPARITY_SCALE)
        base.check_same_size(left, left_path, disparity, disparity_path)
        disparity, valid = base.disparity_and_valid(disparity)

        foreground = None
        if self.object_map_dir is not None:
            object_map_path = self.object_map_dir / f"{image_id}.png"
            object_map = read_label_png(object_map_path)
            base.check_same_size(left, left_path, object_map, object_map_path)
            foreground = object_map > 0

        left_key, right_key = CALIB_KEYS[self.layout.name]
        calibration = read_calibration(self.calib_path(image_id), left_key, right_key)
        return StereoSample(
            image_id=image_id, left=left, right=right, disparity=disparity, valid=valid,
            focal=calibration.focal, baseline=calibration.baseline,
            foreground=foreground,
        )


class Kitti2015Reader(KittiReader):
    layout = KITTI2015_LAYOUT


class Kitti2012Reader(KittiReader):
    layout = KITTI2012_LAYOUT
