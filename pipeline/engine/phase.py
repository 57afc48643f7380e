"""One training phase of the pipeline (pretrain or finetune): data, masks, then `train`.

The pretrain and finetune stages differ only in their data and recipe; this is what they
share: the training dataset with its mask cache, and what to do with a checkpoint left by a
run of other settings (a DVC `persist` output outlives a params change: start over).
"""

from __future__ import annotations

from pathlib import Path

from pipeline.configs import config_from_dict
from pipeline.datasets.training import StereoTrainingDataset
from pipeline.engine.checkpoint import CHECKPOINT_NAME, CheckpointMismatchError
from pipeline.engine.config import ModelConfig, TrainConfig
from pipeline.engine.trainer import train
from pipeline.losses import LossConfig
from pipeline.masks.store import MaskStore


def run_training_phase(reader, masks_path, model_config: ModelConfig, train_config: TrainConfig,
                       loss_config: LossConfig, work_dir, live_dir=None,
                       init_weights=None) -> Path:
    """Train on `reader` with the vehicle masks cached at `masks_path`; return model.pt's path.

    A checkpoint in work_dir from the same settings is resumed; one from other settings (a
    params change since) is deleted and training starts over.
    """
    masks = MaskStore(masks_path).check(ids=reader.ids)
    dataset = StereoTrainingDataset(reader, crop_size=train_config.crop, masks=masks,
                                    train=True, seed=train_config.seed)
    try:
        return train(model_config, train_config, loss_config, dataset, work_dir,
                     init_weights=init_weights, live_dir=live_dir)
    except CheckpointMismatchError as error:
        print(f"{error}\nStarting this phase over: its settings changed since the checkpoint.")
        (Path(work_dir) / CHECKPOINT_NAME).unlink()
        return train(model_config, train_config, loss_config, dataset, work_dir,
                     init_weights=init_weights, live_dir=live_dir)


def phase_configs(model: dict, loss: dict, phase: dict, runtime: dict, loss_section: str = "loss"
                  ) -> tuple[ModelConfig, LossConfig, TrainConfig]:
    """The configs of a training phase from plain dicts (params.yaml's model, loss, phase and
    runtime sections; `loss_section` names the loss's for error messages). The loss's maxdisp
    is the model's; the runtime's device and AMP join the phase's recipe."""
    model_config = config_from_dict(ModelConfig, model, "model")
    loss_config = config_from_dict(LossConfig, {**loss, "maxdisp": model_config.maxdisp},
                                   loss_section, renames={"lambda": "lam"})
    train_config = config_from_dict(TrainConfig, {**phase, **runtime}, "pretrain/finetune")
    return model_config, loss_config, train_config
