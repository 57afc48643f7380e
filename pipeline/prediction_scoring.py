"""Scoring a folder of predicted disparity PNGs against a ground-truth reader.

One function for `lrstereo evaluate` and for the pipeline's evaluate stage (which writes its
predictions first), so both give one and the same metrics dict (see pipeline.metrics).

Invalid predictions: a KITTI PNG value of 0 means "no prediction". KITTI's devkit fills such
pixels from their neighbours before scoring; this project does not. They are scored as they are,
as disparity 0, so each one counts against the method with an error of the full true disparity
(a D1 outlier wherever the true disparity exceeds 3 px; in depth, the prediction is f * B /
MIN_DISPARITY). A method with gaps must fill them itself before writing its PNGs (as the SGBM
baseline does, pipeline.baselines.opencv_sgbm). How many there were is reported next to the metrics,
under "invalid_predictions", counted over the pixels that are scored (valid ground truth).

Foreground: fg/bg figures split by the dataset's own vehicle annotation where a sample has one
(KITTI 2015's obj_map), else by an optional mask cache (pipeline.datasets.foreground_of).
"""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from pipeline.datasets import foreground_of
from pipeline.io import DataFormatError, read_disparity_png
from pipeline.metrics import DEFAULT_DEPTH_EDGES, MetricsAccumulator

INVALID_PREDICTION_POLICY = (
    "PNG value 0 (no prediction) is scored as disparity 0, not interpolated as in KITTI's "
    "devkit: each counts as an error of the full true disparity"
)


def prediction_path(pred_dir, image_id: str) -> Path:
    """Where the prediction of one image is expected: PRED_DIR/<image_id>.png."""
    return Path(pred_dir) / f"{image_id}.png"


def evaluate_prediction_folder(pred_dir, reader, depth_edges=DEFAULT_DEPTH_EDGES,
                               progress: bool = True, masks=None) -> dict:
    """Pooled metrics of PRED_DIR/<image_id>.png (KITTI uint16 / 256 PNGs) over `reader`'s ids.

    `reader` is a dataset reader (pipeline.datasets.make_reader) whose samples carry the
    ground truth: disparity, valid, foreground and f * B. `masks` (a MaskStore: `mask(image_id)`
    -> H x W bool) is the foreground of samples whose `foreground` is None; the dataset's own
    wins where it exists. An image with neither is counted in "all" only.
    Besides the metrics of pipeline.metrics, the dict holds "invalid_predictions": {"pixels":
    scored pixels whose prediction is 0, "share": their fraction of the scored pixels (None
    without any)}: numbers only (a metrics file); INVALID_PREDICTION_POLICY says how they
    were scored (see the module docstring).
    Raises DataFormatError naming the file when a prediction is missing or its size differs
    from the ground truth's, and naming the dataset when no image has any ground truth. Images
    of different sizes in one set are fine.
    """
    pred_dir = Path(pred_dir)
    if not pred_dir.is_dir():
        raise DataFormatError(pred_dir, "prediction folder not found")
    # check every file before the (long) scoring loop, so a missing one fails at once
    for image_id in reader.ids:
        path = prediction_path(pred_dir, image_id)
        if not path.is_file():
            raise DataFormatError(
                path, f"prediction of image '{image_id}' not found: predict every image of the "
                "ground-truth set (or restrict the set with a split list)"
            )

    accumulator = MetricsAccumulator(depth_edges)
    invalid_pixels = scored_pixels = 0
    for index in tqdm(range(len(reader)), desc="evaluate", unit="image", disable=not progress):
        sample = reader[index]
        path = prediction_path(pred_dir, sample.image_id)
        prediction = read_disparity_png(path)
        if prediction.shape != sample.disparity.shape:
            raise DataFormatError(
                path, f"prediction is {prediction.shape[1]}x{prediction.shape[0]} (W x H) but the "
                f"ground truth of '{sample.image_id}' is {sample.disparity.shape[1]}x"
                f"{sample.disparity.shape[0]}: crop the prediction back to the input image size"
            )
        accumulator.update(prediction, sample.disparity, sample.valid,
                           foreground_of(sample, masks), sample.focal_baseline)
        scored = sample.valid & (sample.disparity > 0)  # the pixels MetricsAccumulator scores
        scored_pixels += int(scored.sum())
        invalid_pixels += int((scored & (prediction == 0)).sum())
    if scored_pixels == 0:
        raise DataFormatError(
            getattr(reader, "root", pred_dir),
            f"none of the {len(reader)} images has ground truth (a pixel of valid disparity), so "
            "there is nothing to score: evaluation needs disparity maps (a rig folder holds them "
            "in disparity/<name>.png, uint16 disparity x 256, 0 = none)",
        )
    metrics = accumulator.result()
    metrics["invalid_predictions"] = {
        "pixels": invalid_pixels,
        "share": invalid_pixels / scored_pixels if scored_pixels else None,
    }
    return metrics
