"""Loading PSMNet weights: published checkpoints of the original release, or bare state_dicts.

The original saves `{"epoch": ..., "state_dict": model.state_dict(), "train_loss": ...}` from a
`nn.DataParallel` model, so its keys start with "module.". Checkpoints from PyTorch < 0.4.1 lack
the BatchNorm `num_batches_tracked` buffers; PyTorch fills those in itself, so they are not
reported missing. Such a file holds plain values and tensors only, so it loads with
weights_only=True.

For inference such a checkpoint needs its settings given (it records none):
`lrstereo predict --checkpoint X.tar --maxdisp 192 --align-corners`, or
`pipeline.stereo.StereoModel.load("X.tar", maxdisp=192, align_corners=True)`.

The original's checkpoints (KITTI 2015, KITTI 2012, Scene Flow of 2018) fit
`PSMNet(maxdisp=192, width=32, num_hourglasses=3, variant="stackhourglass", negate_cost=False,
align_corners=True)`:

- negate_cost=False: the released code regresses over softmax(+cost).
- align_corners=True is how those weights were trained, by the author's word (JiaRenChang/PSMNet
  issue #61 and README: "add align_corners=True to upsample functions" for PyTorch 0.4+; their
  first models were trained under torch 0.4.1), and what the released code's `F.upsample` calls
  did under PyTorch <= 0.3.1.
- The released code run unchanged under today's PyTorch computes align_corners=False (the
  default since 0.4.0), so align_corners=False is what reproduces *its outputs* now. The
  README does not say which setting trained its 2021 "Scene Flow (torch 1.8.1)" model; the
  released code unchanged would have trained it with False: compare both on a few images.

tests/test_published_weights.py measures both against the original code on one 256 x 512 pair
(seeded random weights saved as the original saves them, maxdisp 48): align_corners=False
matches the original as today's torch runs it, align_corners=True matches it under torch 0.3's
interpolation, both bit-identically (max difference 0.0 px); the other setting misses by up to
43 px (4.6 px on average) with those random weights.
"""

from __future__ import annotations

import errno
import re
from pathlib import Path

import torch
from torch import nn

from pipeline.errors import UserError

# Prefix that nn.DataParallel / DistributedDataParallel put in front of every key.
WRAPPER_PREFIX = "module."
# A BatchNorm buffer old checkpoints lack; BatchNorm's own loader fills it in.
OPTIONAL_KEY_SUFFIX = "num_batches_tracked"
# How many mismatching key names an error message lists.
KEYS_SHOWN = 5


# The model settings a model.pt stores as "model_config" (pipeline.engine.training_config.ModelConfig),
# in the order an error message lists them.
MODEL_SETTINGS = ("variant", "width", "num_hourglasses", "maxdisp", "align_corners",
                  "negate_cost")
# How many tensors of differing shape an error message lists.
SHAPES_SHOWN = 3


class CheckpointError(UserError, ValueError):
    """A checkpoint file is missing, unreadable, or does not fit the model."""

    def __init__(self, path, problem: str):
        self.path = Path(path)
        self.problem = problem  # the message without the file name, for a caller's hint
        super().__init__(f"{path}: {problem}")


def _unreadable_reason(error: Exception) -> str:
    """Why torch.load(weights_only=True) failed, in our words.

    torch's own message is not passed on: for most failures it advises weights_only=False,
    which would run any code the file carries. Only the name of a refused Python object is kept.
    """
    if isinstance(error, EOFError):
        return "it is empty or cut short"
    message = str(error)
    if "zip archive" in message or "central directory" in message:
        return "it is truncated or corrupt (not a complete archive as torch.save writes)"
    refused = re.search(r"Unsupported global: GLOBAL ([\w.]+)", message)
    if refused:
        return (f"it holds a Python object ({refused.group(1)}) beyond tensors and plain values, "
                "which this project never unpickles; re-save just its state_dict with torch.save")
    return "it is not a file written by torch.save"


def read_checkpoint_file(path, not_found_hint: str = "check the path"):
    """What torch.save stored in `path`, loaded safely (weights_only=True) onto the CPU.

    Raises CheckpointError naming the file when it is missing or is not a checkpoint.
    """
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(path, "is a folder, not a checkpoint file; give the file's path "
                                    "(e.g. models/finetune/model.pt)")
    if not path.is_file():
        raise CheckpointError(path, f"checkpoint file not found; {not_found_hint}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except OSError as error:
        if error.errno in (errno.EACCES, errno.EPERM, errno.EIO):  # the file, not its bytes
            raise CheckpointError(path, f"cannot be read: {error.strerror or error}") from None
        # torch's zip reader seeks past a cut archive's end: EINVAL, not a reading failure
        raise CheckpointError(
            path, "not a checkpoint of this project (a model.pt written by training, or a "
                  "PyTorch state_dict): it is truncated or corrupt (not a complete archive as "
                  "torch.save writes)") from None
    except Exception as error:  # noqa: BLE001 (torch raises many kinds for a foreign file)
        raise CheckpointError(
            path, f"not a checkpoint of this project (a model.pt written by training, or a "
                  f"PyTorch state_dict): {_unreadable_reason(error)}"
        ) from None


def _state_dict_of(path, checkpoint) -> dict[str, torch.Tensor]:
    state = checkpoint.get("state_dict", checkpoint) if isinstance(checkpoint, dict) else None
    if not isinstance(state, dict) or not all(
            isinstance(key, str) and isinstance(value, torch.Tensor)
            for key, value in state.items()):
        raise CheckpointError(path, "not a checkpoint of this project: it holds neither a "
                                    "state_dict nor a dict with a 'state_dict' entry of tensors")
    if state and all(key.startswith(WRAPPER_PREFIX) for key in state):
        state = {key[len(WRAPPER_PREFIX):]: value for key, value in state.items()}
    return state


def read_state_dict(path) -> dict[str, torch.Tensor]:
    """The state_dict stored in `path` (a checkpoint dict with "state_dict", or bare), on CPU,
    with a DataParallel "module." prefix removed."""
    checkpoint = read_checkpoint_file(
        path, "check the path (a published PSMNet checkpoint must be downloaded by hand)")
    return _state_dict_of(path, checkpoint)


def _key_list(keys) -> str:
    if not keys:
        return "none"
    keys = sorted(keys)
    shown = ", ".join(keys[:KEYS_SHOWN])
    more = f" and {len(keys) - KEYS_SHOWN} more" if len(keys) > KEYS_SHOWN else ""
    return f"{len(keys)} ({shown}{more})"


def state_settings(state: dict) -> dict:
    """The settings a PSMNet state_dict's tensors show: variant, width (dres0's first 3D conv:
    width x 2 width x 3 x 3 x 3) and, for the stacked variant, num_hourglasses (its classif<k>
    heads); {} for a state_dict of another network."""
    width_weight = state.get("dres0.0.0.weight")
    if not isinstance(width_weight, torch.Tensor) or width_weight.dim() != 5:
        return {}
    modules = {key.split(".")[0] for key in state}
    if "classify" in modules:
        return {"variant": "basic", "width": int(width_weight.shape[0])}
    hourglasses = sum(1 for name in modules if re.fullmatch(r"classif\d+", name))
    return {"variant": "stackhourglass", "width": int(width_weight.shape[0]),
            "num_hourglasses": hourglasses}


def model_settings(model: nn.Module) -> dict:
    """The MODEL_SETTINGS of a PSMNet, as far as the module shows them (width: its 3D layers)."""
    settings = {name: getattr(model, name) for name in MODEL_SETTINGS if hasattr(model, name)}
    width_weight = model.state_dict().get("dres0.0.0.weight")  # (width, 2 * width, 3, 3, 3)
    if width_weight is not None:
        settings["width"] = int(width_weight.shape[0])
    return settings


def _settings_difference(model_config, model: nn.Module) -> str | None:
    """'trained with width 16, ...; this model has width 8, ...', or None where nothing differs
    that both name (or the checkpoint stores no model_config)."""
    if not isinstance(model_config, dict):
        return None
    trained = dict(model_config)
    if trained.get("variant") == "basic":  # the basic variant has no hourglasses
        trained["num_hourglasses"] = 0
    current = model_settings(model)
    differing = [name for name in MODEL_SETTINGS
                 if name in trained and name in current and trained[name] != current[name]]
    if not differing:
        return None

    def listed(settings):
        return ", ".join(f"{name} {settings[name]}" for name in differing)

    return (f"checkpoint was trained with {listed(trained)}; this model has {listed(current)}. "
            "Build the model with the checkpoint's settings, or give a checkpoint of this "
            "model's settings")


def _shape_mismatches(state: dict, model: nn.Module) -> str | None:
    """One line on the tensors whose shape differs between `state` and the model, or None."""
    model_state = model.state_dict()
    differing = [key for key, value in model_state.items()  # the model's order: first layers first
                 if key in state and state[key].shape != value.shape]
    if not differing:
        return None

    def shape(tensor) -> str:
        return "x".join(str(size) for size in tensor.shape) or "scalar"

    shown = "; ".join(f"{key}: checkpoint {shape(state[key])}, model {shape(model_state[key])}"
                      for key in differing[:SHAPES_SHOWN])
    more = f"; and {len(differing) - SHAPES_SHOWN} more" if len(differing) > SHAPES_SHOWN else ""
    return (f"{len(differing)} tensors differ in shape from the model's ({shown}{more}): it was "
            "trained with other model settings (e.g. width); build the model with the "
            "checkpoint's settings")


def load_psmnet_checkpoint(path, model: nn.Module, strict: bool = True):
    """Load the weights in `path` into `model` (in place); returns load_state_dict's result
    (missing_keys, unexpected_keys), which strict=True guarantees empty.

    Raises CheckpointError, naming the file, when it is missing or unreadable, or when its
    tensor shapes (with strict=True: also its keys) do not match the model. Where the file
    stores a model_config (a model.pt), the error names the settings that differ; otherwise it
    sums the mismatches up in one line.
    """
    checkpoint = read_checkpoint_file(
        path, "check the path (a published PSMNet checkpoint must be downloaded by hand)")
    state = _state_dict_of(path, checkpoint)
    model_config = checkpoint.get("model_config") if isinstance(checkpoint, dict) else None

    model_keys = set(model.state_dict())
    missing = {key for key in model_keys - set(state) if not key.endswith(OPTIONAL_KEY_SUFFIX)}
    unexpected = set(state) - model_keys
    keys_differ = strict and (missing or unexpected)
    shapes = _shape_mismatches(state, model)
    if keys_differ or shapes:
        settings = _settings_difference(model_config, model)
        if settings:
            raise CheckpointError(path, settings)
        problems = []
        if keys_differ:
            problems.append(f"keys do not match the model: missing {_key_list(missing)}, "
                            f"unexpected {_key_list(unexpected)}. Build the model with the "
                            "checkpoint's settings (variant, width, num_hourglasses), or pass "
                            "strict=False to load the matching part")
        if shapes:
            problems.append(shapes)
        raise CheckpointError(path, "; ".join(problems))
    return model.load_state_dict(state, strict=strict)
