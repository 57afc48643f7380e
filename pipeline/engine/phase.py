"""One training phase of the pipeline (pretrain or finetune): data, masks, then `train`.

The pretrain and finetune stages differ only in their data and recipe; this is what they
share: the training dataset with its mask cache, checked against the mask settings the caller
expects, the content fingerprints of both (so that a checkpoint of other data is never
resumed), and what to do with a checkpoint left by a run of other settings or inputs (a DVC
`persist` output outlives a change: start over).
"""

from __future__ import annotations

import time
from pathlib import Path

from pipeline.datasets.training import StereoTrainingDataset
from pipeline.engine.trainer import train
from pipeline.engine.training_checkpoint import CHECKPOINT_NAME, CheckpointMismatchError
from pipeline.engine.training_config import ModelConfig, TrainConfig
from pipeline.fingerprint import dataset_manifest, file_sha256
from pipeline.losses import LossConfig
from pipeline.masks.store import MaskStore


def training_inputs(reader, masks_path) -> dict[str, str]:
    """Content fingerprints of a phase's inputs: which images (the split), their files, and
    the mask cache. Keys name the input in a checkpoint-mismatch message."""
    manifest = dataset_manifest(reader)
    return {"input.image_ids": manifest["image_ids"], "input.image_files": manifest["files"],
            "input.mask_cache": file_sha256(masks_path)}


def run_training_phase(reader, masks_path, model_config: ModelConfig, train_config: TrainConfig,
                       loss_config: LossConfig, work_dir, live_dir=None,
                       init_weights=None, mask_settings=None) -> Path:
    """Train on `reader` with the vehicle masks cached at `masks_path`; return model.pt's path.

    mask_settings: attributes the cache must have been made with (e.g. score_threshold,
    mask_threshold, classes); a cache of other settings is refused (MaskCacheError).
    A checkpoint in work_dir from the same settings and inputs is resumed; one from other
    settings or inputs is deleted and training starts over.
    """
    masks = MaskStore(masks_path).check(mask_settings, ids=reader.ids)
    started = time.perf_counter()
    inputs = training_inputs(reader, masks_path)
    print(f"fingerprinted {len(reader)} samples and the mask cache in "
          f"{time.perf_counter() - started:.1f} s")
    dataset = StereoTrainingDataset(reader, crop_size=train_config.crop, masks=masks,
                                    train=True, seed=train_config.seed)
    try:
        return train(model_config, train_config, loss_config, dataset, work_dir,
                     init_weights=init_weights, live_dir=live_dir, inputs=inputs)
    except CheckpointMismatchError as error:
        print(f"{error}\nStarting this phase over: its settings or inputs changed since the "
              "checkpoint.")
        (Path(work_dir) / CHECKPOINT_NAME).unlink()
        return train(model_config, train_config, loss_config, dataset, work_dir,
                     init_weights=init_weights, live_dir=live_dir, inputs=inputs)
