"""Training, evaluation and prediction around PSMNet.

- config: ModelConfig, TrainConfig, build_model, resolve_device
- trainer: train() with per-epoch checkpoints, exact resume, NaN stop, AMP, DDP
- checkpoint: checkpoint/model file formats and the settings fingerprint
- distributed: torchrun / DDP helpers
- evaluate: evaluate_model(), depth_bin_rows()
- predict: one stereo pair -> disparity, depth, point cloud
"""

from pipeline.engine.checkpoint import CheckpointMismatchError
from pipeline.engine.config import ModelConfig, TrainConfig, build_model, resolve_device
from pipeline.engine.evaluate import depth_bin_rows, evaluate_model
from pipeline.engine.predict import load_model, predict_files
from pipeline.engine.trainer import TrainingDivergedError, read_train_summary, train

__all__ = [
    "CheckpointMismatchError",
    "ModelConfig",
    "TrainConfig",
    "TrainingDivergedError",
    "build_model",
    "depth_bin_rows",
    "evaluate_model",
    "load_model",
    "predict_files",
    "read_train_summary",
    "resolve_device",
    "train",
]
