"""Training checkpoints: file formats, RNG states, and the fingerprint of the run's settings.

`checkpoint.pt` (written after every epoch) holds everything needed to continue a run exactly
where the last finished epoch left it: model, optimizer, scheduler and AMP scaler states, the
RNG states of torch, numpy and random, the epoch and step counters, and a fingerprint of the
settings. A checkpoint whose fingerprint differs from the current settings is refused, naming
the settings that differ, rather than silently resumed.

`model.pt` (written once, at the end) holds {"state_dict", "model_config"}: the format
pipeline.models.weights.load_psmnet_checkpoint reads, plus what is needed to rebuild the model.

Both load with torch.load(weights_only=True): only tensors and plain Python values are stored.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import random
from pathlib import Path

import numpy as np
import torch

from pipeline.checkpoint_files import atomic_torch_save, differing_settings, set_python_random_state
from pipeline.errors import UserError
from pipeline.fingerprint import file_sha256

CHECKPOINT_NAME = "checkpoint.pt"
MODEL_NAME = "model.pt"

# TrainConfig fields that do not change the weights a run produces (how fast or where it runs,
# how often it logs) or that may grow on resume (epochs: continue a finished run for longer).
# settings that change no value of the run (activation checkpointing recomputes exactly)
FINGERPRINT_EXCLUDED_TRAIN_FIELDS = ("epochs", "workers", "device", "log_every",
                                     "activation_checkpointing")


class CheckpointMismatchError(UserError, RuntimeError):
    """A checkpoint in the work dir was written with other settings than the current run's, or
    is no checkpoint of this project. `reason` says which, without the advice of the message
    (for a caller that starts over by itself)."""

    def __init__(self, path, reason: str, advice: str):
        super().__init__(f"{path} {reason}. {advice}")
        self.path, self.reason = Path(path), reason


def config_dict(config) -> dict:
    """A dataclass config as a plain, JSON-serialisable dict (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def run_settings(model_config, train_config, loss_config, dataset_size: int,
                 init_weights=None, inputs: dict | None = None,
                 loss_renames: dict[str, str] | None = None) -> dict:
    """What determines a run's weights, as a flat {"section.key": value} dict: the configs, the
    dataset size, the init weights' content hash, and `inputs` (content fingerprints of the
    data the caller feeds, e.g. {"input.image_ids": ..., "input.mask_cache": ...}; see
    pipeline.fingerprint). loss_renames (a loss section's key -> LossConfig's field, i.e.
    pipeline.losses.LOSS_PARAMS_RENAMES): loss keys spelled as the user spells them
    (`loss.lambda`, not the field `lam`), so that a mismatch names the key the user typed."""
    train = config_dict(train_config)
    for name in FINGERPRINT_EXCLUDED_TRAIN_FIELDS:
        train.pop(name, None)
    loss_keys = {field: key for key, field in (loss_renames or {}).items()}
    settings = {f"model.{k}": v for k, v in config_dict(model_config).items()}
    settings.update({f"train.{k}": v for k, v in train.items()})
    settings.update({f"loss.{loss_keys.get(k, k)}": v for k, v in config_dict(loss_config).items()})
    settings["data.size"] = int(dataset_size)
    settings["input.init_weights"] = None if init_weights is None else file_sha256(init_weights)
    settings.update(inputs or {})
    return settings


def fingerprint(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()


def check_settings(path, stored: dict, current: dict) -> None:
    """Raise CheckpointMismatchError naming the keys where a checkpoint's settings differ."""
    if fingerprint(stored) == fingerprint(current):
        return
    details = ", ".join(f"{key}: {_shown(stored.get(key))} -> {_shown(current.get(key))}"
                        for key in differing_settings(stored, current))
    raise CheckpointMismatchError(
        path, f"was written by a run with other settings or inputs ({details})",
        f"Delete {path} to train afresh, or restore the old settings and inputs to resume it.")


def _shown(value) -> str:
    """A setting as an error message shows it: content hashes cut to 12 characters."""
    if isinstance(value, str) and len(value) == 64:
        return repr(value[:12] + "...")
    return repr(value)


# --- RNG states -----------------------------------------------------------------------------

def rng_states() -> dict:
    """The RNG states of torch (CPU and every CUDA device), numpy and random, weights_only-safe."""
    kind, keys, position, has_gauss, cached_gaussian = np.random.get_state()
    states = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": kind,
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "position": int(position),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached_gaussian),
        },
        "random": random.getstate(),
    }
    if torch.cuda.is_available():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def restore_rng_states(states: dict) -> None:
    torch.set_rng_state(states["torch"])
    numpy_state = states["numpy"]
    np.random.set_state((
        numpy_state["kind"],
        numpy_state["keys"].numpy().astype(np.uint32),
        numpy_state["position"],
        numpy_state["has_gauss"],
        numpy_state["cached_gaussian"],
    ))
    set_python_random_state(random, states["random"])
    if "cuda" in states and torch.cuda.is_available():
        cuda_states = states["cuda"][: torch.cuda.device_count()]
        torch.cuda.set_rng_state_all(cuda_states)


# --- files ----------------------------------------------------------------------------------

def load_training_checkpoint(path) -> dict:
    """A checkpoint.pt as a dict (tensors on the CPU); a clear error if it cannot be read."""
    path = Path(path)
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 (any unreadable file: say which, not torch's advice)
        raise CheckpointMismatchError(
            path, "is not a training checkpoint of this project (truncated, or another kind of "
                  f"file: {type(error).__name__})", "Delete it to train afresh.") from None
    if not isinstance(checkpoint, dict) or "settings" not in checkpoint:
        raise CheckpointMismatchError(
            path, "is not a training checkpoint of this project (no recorded settings)",
            "Delete it to train afresh.")
    return checkpoint


def save_model(path, state_dict: dict, model_config) -> None:
    """The final weights: {"state_dict": ..., "model_config": {...}} (load_psmnet_checkpoint)."""
    cpu_state = {key: value.detach().cpu() for key, value in state_dict.items()}
    atomic_torch_save({"state_dict": cpu_state, "model_config": config_dict(model_config)}, path)


def read_model_config(path) -> dict:
    """The model_config dict stored in a model.pt written by `save_model`.

    Raises CheckpointError naming the file when it is missing, not a checkpoint, or one
    without a model_config.
    """
    # imported here, not at the top: this module stays free of the network code
    from pipeline.models.weights import CheckpointError, read_checkpoint_file

    saved = read_checkpoint_file(path, "train one, or fix the path")
    if not isinstance(saved, dict) or not isinstance(saved.get("model_config"), dict):
        raise CheckpointError(
            path, "holds no 'model_config': it is not a model.pt written by the trainer. "
                  "Give the model settings explicitly (pipeline.engine.training_config.ModelConfig) instead."
        )
    return saved["model_config"]
