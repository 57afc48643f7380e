"""Ground truth and files: KITTI 2015 disparity maps, object maps, annotations, render_dataset.

render_dataset writes a whole set into a temporary sibling folder and swaps it in only when it
is complete, so an interrupted render never leaves a half-written or mixed dataset. Each file
goes through pipeline.output_files (a failed write is one OutputFileError naming the file).
"""

from __future__ import annotations

import os
import re
import shutil
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.datasets.synthetic.stereo_pair import RenderedPair, render_example
from pipeline.datasets.synthetic.synth_config import SynthConfig
from pipeline.errors import UserError
from pipeline.geometry import disparity_from_depth
from pipeline.io import (
    CALIB_KEYS,
    write_calibration,
    write_disparity_png,
    write_image,
    write_label_png,
)
from pipeline.output_files import (
    OutputFileError,
    failures_named,
    process_is_running,
    write_json,
)


def image_id(index: int) -> str:
    """KITTI 2015 naming: pair i is NNNNNN_10."""
    return f"{index:06d}_10"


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
    write_json(out_dir / "annotations" / f"{name}.json", annotation)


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
    in place. An interrupted render therefore leaves out_dir as it was. A render killed outright
    (SIGKILL, a power loss) cannot remove its hidden sibling folders; the next render into
    out_dir removes them (`_clear_stale_siblings`). The config checked itself when it was made
    (SynthConfig).
    """
    out_dir = Path(out_dir).absolute()  # "." has no name to build a sibling's from
    _clear_stale_siblings(out_dir)
    _check_output_folder(out_dir, replace)

    rendering = _sibling_name(out_dir, "rendering", os.getpid())
    try:
        with failures_named(out_dir):  # a folder that cannot be made or renamed: one line
            out_dir.parent.mkdir(parents=True, exist_ok=True)
            _render_into(rendering, config, progress, workers)
            _swap_in(rendering, out_dir)
    except OutputFileError as error:  # said of out_dir, not of a file in the hidden folder
        raise OutputFileError(out_dir, error.reason) from error
    return [image_id(i) for i in range(config.num_images)]


def _sibling_name(out_dir: Path, role: str, pid: int) -> Path:
    """A hidden sibling of out_dir: `.<name>.rendering-<pid>` (the set being rendered) or
    `.<name>.old-<pid>` (the set being replaced, during the swap)."""
    return out_dir.with_name(f".{out_dir.name}.{role}-{pid}")


def _clear_stale_siblings(out_dir: Path) -> None:
    """Remove what a killed render into out_dir left: its half-rendered folder; and its old
    set, which is deleted when out_dir holds the new one and put back when the kill came
    between the two renames of the swap (out_dir missing)."""
    sibling = re.compile(re.escape(f".{out_dir.name}.") + r"(?P<role>rendering|old)-(?P<pid>\d+)")
    try:
        entries = sorted(out_dir.parent.iterdir())
    except OSError:  # no such folder yet, or one that may not be listed: nothing of ours there
        return
    for path in entries:
        match = sibling.fullmatch(path.name)
        if match is None or not path.is_dir() or process_is_running(int(match["pid"])):
            continue
        if match["role"] == "old" and not out_dir.exists():
            with failures_named(out_dir):  # the swap was cut off: the old set is the dataset
                os.replace(path, out_dir)
        else:
            shutil.rmtree(path, ignore_errors=True)


def _render_into(rendering: Path, config: SynthConfig, progress: bool, workers: int) -> None:
    """Write every pair into the temporary folder `rendering`; on any failure, delete it."""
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


def _swap_in(rendering: Path, out_dir: Path) -> None:
    """The new set is complete: swap it in, then delete the old one."""
    if out_dir.exists():
        old = _sibling_name(out_dir, "old", os.getpid())
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out_dir, old)
        os.replace(rendering, out_dir)
        shutil.rmtree(old)
    else:
        os.replace(rendering, out_dir)
