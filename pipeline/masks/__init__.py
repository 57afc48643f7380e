"""Foreground (vehicle) masks from Mask R-CNN, cached in HDF5.

- `label_spaces`: the one map from detector labels (COCO, or the detector trained here) to vehicles.
- `detector`: offline Mask R-CNN builds (R50-FPN v1/v2, a light R18-FPN), weights, checkpoints.
- `annotations`: the synthetic benchmark's instance annotations as detection targets.
- `detector_training`: training the light detector from scratch on the synthetic benchmark.
- `store`: the HDF5 mask cache (`MaskStore`, `MaskCacheError`, deterministic atomic writes;
  `foreground_masks`: a dataset's own foreground, else a cache, for the fg/bg split).
- `mask_cache_writer`: the masks stage's loop (batched, resumable, torchrun-sharded).
- `quality`: pixel IoU / precision / recall of cached masks against ground-truth foreground.

Nothing is imported here, so reading the cache does not load torchvision.
"""
