"""Depth from Python: load a trained model, predict a rectified stereo pair.

    from pipeline.stereo import StereoModel

    model = StereoModel.load("models/finetune/model.pt")        # a model.pt: its settings inside
    model = StereoModel.load("pretrained_sceneflow.tar",        # the original PSMNet's .tar:
                             maxdisp=192, align_corners=True)   # settings given
    prediction = model.predict("left.png", "right.png", focal=721.5, baseline=0.54)
    prediction.disparity            # H x W float32, px
    prediction.depth                # H x W float32, m (None without focal and baseline)
    prediction.colored_disparity    # H x W x 3 uint8 RGB
    points, colors = prediction.point_cloud(max_depth=80)   # (N, 3) float32 m, (N, 3) uint8
    prediction.save("out/")         # the files of `lrstereo predict --left --right --out`

`predict` takes two image files or two H x W x 3 uint8 RGB arrays of one size. `load` takes
device ("auto", "cpu", "cuda") and precision ("auto", "fp32", "bf16", "fp16") as
`lrstereo predict --device --precision` does.

These are the objects `lrstereo predict` itself runs on (pipeline.engine.stereo_prediction);
this module only gives them a short address. Errors that name a file or argument and its fix
are `UserError`s. `pipeline/__init__.py` does not import this module: importing `pipeline`
stays free of torch.
"""

from __future__ import annotations

from pipeline.engine.model_loading import ORIGINAL_PSMNET, ModelSettingsError
from pipeline.engine.prediction_inputs import PairCalibration
from pipeline.engine.stereo_prediction import StereoModel, StereoPrediction
from pipeline.errors import UserError
from pipeline.models.weights import CheckpointError

__all__ = [
    "ORIGINAL_PSMNET",
    "CheckpointError",
    "ModelSettingsError",
    "PairCalibration",
    "StereoModel",
    "StereoPrediction",
    "UserError",
]
