"""What each mask source marks (pipeline.engine.mask_sources), over a dataset's training pairs:
the pixel share, the true depth of the marked pixels, and whether they are vehicles.

The questions a control must answer before a conclusion rests on it: a mask "without
semantics" must mark vehicles no more often than chance (the vehicles' share of the pixels with
ground truth), the detector's masks nearly always; and a control matched by depth must mark
pixels at the detector's depths: the total variation distance of its depth histogram (10 m
bins) from the detector's, its share nearer than 5 m, and its pixels at 50-80 m and beyond
80 m per detector pixel there.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from pipeline.datasets import make_reader
from pipeline.datasets.splits import read_split
from pipeline.engine.mask_sources import (
    DEPTH_MATCHED_SOURCES,
    MASK_SOURCES,
    DepthMatchedMasks,
    ShuffledMasks,
)
from pipeline.geometry import depth_from_disparity
from pipeline.masks.store import MaskStore
from study.statistics import summarize

FAR_DEPTH_M = 50.0
NEAR_DEPTH_M = 5.0  # nearer than this the road is not yet visible: no background pixels
# the histogram's bins (m), the last open, as the depth metrics' bins
HISTOGRAM_EDGES_M = (0, 10, 20, 30, 40, 50, 60, 70, 80, np.inf)
FAR_BAND_M = (50.0, 80.0)


def depth_match(depth: np.ndarray, detector: np.ndarray) -> dict:
    """How a source's marked depths (m) compare with the detector mask's: the total variation
    distance of their 10 m histograms (0: the same shares, 1: disjoint), over all depths and
    from NEAR_DEPTH_M on (where background exists), the share (%) nearer than NEAR_DEPTH_M, and the pixels at 50-80 m and beyond 80 m per detector pixel there."""
    def distance(mine, theirs):
        counts = np.histogram(mine, HISTOGRAM_EDGES_M)[0].astype(float)
        reference = np.histogram(theirs, HISTOGRAM_EDGES_M)[0].astype(float)
        return 0.5 * float(np.abs(counts / max(counts.sum(), 1)
                                  - reference / max(reference.sum(), 1)).sum())

    def per_detector_pixel(low, high):
        mine = ((depth >= low) & (depth < high)).sum()
        theirs = ((detector >= low) & (detector < high)).sum()
        return float(mine / theirs) if theirs else None

    return {"depth_tv_distance": distance(depth, detector),
            "depth_tv_distance_beyond_near": distance(depth[depth >= NEAR_DEPTH_M],
                                                      detector[detector >= NEAR_DEPTH_M]),
            "depth_near_share": float(100.0 * (depth < NEAR_DEPTH_M).mean()) if depth.size
            else None,
            "far_band_per_detector_pixel": per_detector_pixel(*FAR_BAND_M),
            "beyond_80_per_detector_pixel": per_detector_pixel(HISTOGRAM_EDGES_M[-2], np.inf)}


def mask_source_stats(project, data: dict, masks_path, seed: int = 0) -> dict:
    """Per mask source, over the training pairs of `data` (params.yaml's data.finetune or
    data.pretrain, paths relative to `project`) with the cache at `masks_path`: the share (%) of pixels each image's
    mask marks (mean, sd over images); of the marked pixels with ground truth, the true depth
    (median, share beyond 50 m); the share of them on true vehicles (obj_map) against chance;
    the mean per-image IoU with the vehicles; the marked pixels with ground truth per such
    pixel of the detector's mask (1.0: as many, as the depth-matched sources aim for)."""
    ids = None if data["train_split"] is None else read_split(project / data["train_split"])
    reader = make_reader(data["kind"], project / data["root"], ids=ids, **data["options"])
    store = MaskStore(masks_path)
    # the random sources draw their masks into files of their own, removed at the end
    drawn = tempfile.TemporaryDirectory(prefix="mask-statistics-")
    random_sources = {source: DepthMatchedMasks(store, reader, seed, source,
                                                Path(drawn.name) / f"{source}.h5")
                      for source in DEPTH_MATCHED_SOURCES}
    random_sources["shuffled"] = ShuffledMasks(store, reader.ids, seed)
    tally = {source: {"share": [], "depth": [], "on_vehicles": 0, "marked": 0, "iou": []}
             for source in MASK_SOURCES}
    vehicle_pixels = truth_pixels = detector_marked = 0
    for image_id in reader.ids:
        sample = reader.load(image_id)
        vehicles = np.asarray(sample.foreground, dtype=bool)
        masks = {"detector": store.mask(image_id), "oracle": vehicles,
                 **{name: source.mask(image_id) for name, source in random_sources.items()}}
        has_depth = sample.valid & (sample.disparity > 0)
        vehicle_pixels += int((vehicles & has_depth).sum())
        truth_pixels += int(has_depth.sum())
        detector_marked += int((np.asarray(masks["detector"], dtype=bool) & has_depth).sum())
        for source, mask in masks.items():
            mask = np.asarray(mask, dtype=bool)
            record = tally[source]
            record["share"].append(100.0 * mask.mean())
            marked = mask & has_depth
            record["depth"].append(depth_from_disparity(sample.disparity[marked],
                                                        sample.focal_baseline, 1.0))
            record["on_vehicles"] += int((marked & vehicles).sum())
            record["marked"] += int(marked.sum())
            union = (mask | vehicles).sum()
            record["iou"].append(float((mask & vehicles).sum() / union) if union else 1.0)
    drawn.cleanup()
    sources = {}
    detector_depth = np.concatenate(tally["detector"]["depth"])
    for source, record in tally.items():
        depth = np.concatenate(record["depth"])
        share = summarize(record["share"])
        sources[source] = {
            "share_mean": share.mean,
            "share_sd": share.sd,
            "depth_median": float(np.median(depth)) if depth.size else None,
            "depth_far_share": float(100.0 * (depth > FAR_DEPTH_M).mean()) if depth.size else None,
            "on_vehicles_share": 100.0 * record["on_vehicles"] / max(record["marked"], 1),
            "iou_with_vehicles": summarize(record["iou"]).mean,
            "marked_per_detector_pixel": record["marked"] / max(detector_marked, 1),
            **depth_match(depth, detector_depth),
        }
    return {"images": len(reader.ids), "random_seed": seed,
            "chance_on_vehicles_share": 100.0 * vehicle_pixels / max(truth_pixels, 1),
            "sources": sources}
