"""PSMNet, the network LR-PSMNet trains: model, checkpoint loading, full-image inference."""

from pipeline.models.cost_volume import build_concat_cost_volume
from pipeline.models.inference import pad_to_multiple, predict_full_image
from pipeline.models.psmnet import PSMNet, disparity_regression
from pipeline.models.weights import CheckpointError, load_psmnet_checkpoint, read_state_dict

__all__ = [
    "CheckpointError",
    "PSMNet",
    "build_concat_cost_volume",
    "disparity_regression",
    "load_psmnet_checkpoint",
    "pad_to_multiple",
    "predict_full_image",
    "read_state_dict",
]
