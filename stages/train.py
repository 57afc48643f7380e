"""Stages pretrain and finetune: train PSMNet on one phase's data (`python stages/train.py PHASE`).

pretrain starts from scratch on data.pretrain (as the paper pretrains on DrivingStereo), or
from pretrain.init_weights (e.g. the original PSMNet's Scene Flow checkpoint); with epochs 0 it
trains nothing and models/pretrain/model.pt holds those weights, so that finetuning starts from
published weights directly. finetune starts from models/pretrain/model.pt on data.finetune's
train split (KITTI 2015).
Each reads params: data.<phase>, model, runtime, the masks settings the cache must have been
made with, and its own section (pretrain or finetune). Finetuning trains with the loss
section; pretraining with its own pretrain.loss, so that an experiment on the loss
(`dvc exp run -S loss.lambda=...`) can reuse one pretrained model.

Processes: with runtime.nproc_per_node (or nnodes) above 1 the stage launches itself under
torch's torchrun, one process per GPU (gloo on the CPU), batch_size staying the global batch.

The phase's work files, models/<phase>/checkpoint.pt, its DVCLive log models/<phase>/live/ and a
depth-matched control's drawn masks (models/<phase>/control_masks.h5), are not DVC outputs:
they outlive a kill and a change of params, code or data, and DVC's run cache can restore a
finished stage (so experiments that share a pretraining train it once). A checkpoint of the same
settings and inputs (the pipeline package's code among them) is resumed; one of others is
started over from scratch, and replaced at the end of the first new epoch
(`run_training_phase`). At the end the log is copied to results/<phase>/live/ for DVC's plots.
"""

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from portable_start import start_pinned_if_portable

start_pinned_if_portable(__name__)  # before torch and numpy load: their imports paid once

from dvclive_logger import DVCLiveLogger
from stage_params import (
    RuntimeSettings,
    apply_runtime_settings,
    dataset_reader,
    load_params,
    mask_settings,
    reject_set_elsewhere,
    runtime_settings,
)

from pipeline.config_dicts import ConfigError, checked_value, config_from_dict
from pipeline.datasets.training import StereoTrainingDataset
from pipeline.engine.mask_sources import DEPTH_MATCHED_SOURCES, DepthMatchedMasks, ShuffledMasks
from pipeline.engine.trainer import TrainingLogger, TrainingResult, process_batch_size, train
from pipeline.engine.training_checkpoint import CheckpointMismatchError
from pipeline.engine.training_config import ModelConfig, TrainConfig
from pipeline.errors import exit_code_of
from pipeline.fingerprint import training_inputs
from pipeline.losses import LOSS_PARAMS_RENAMES, LossConfig
from pipeline.masks.store import MaskStore
from pipeline.output_files import write_json
from pipeline.runtime import RENDEZVOUS_TIMEOUT_S, launched_with_torchrun, torchrun_command

PHASES = ("pretrain", "finetune")
PRETRAINED = Path("models/pretrain/model.pt")
# keys of the pretrain section that are not TrainConfig fields
PRETRAIN_OWN_KEYS = ("loss", "init_weights")


def loss_config(section: dict, name: str, maxdisp: int) -> LossConfig:
    """A loss section (`loss` or `pretrain.loss`) as LossConfig; maxdisp is the model's."""
    reject_set_elsewhere(section, name)
    return config_from_dict(LossConfig, {**(section or {}), "maxdisp": maxdisp}, name,
                            LOSS_PARAMS_RENAMES)


def train_config(section: dict, name: str, runtime: RuntimeSettings) -> TrainConfig:
    """A phase's recipe (without its loss) as TrainConfig, joined by the runtime settings."""
    reject_set_elsewhere(section, name)
    return config_from_dict(TrainConfig, {**section, "device": runtime.device,
                                          "precision": runtime.precision,
                                          "activation_checkpointing":
                                              runtime.activation_checkpointing}, name)


def phase_configs(params: dict, phase: str) -> tuple[ModelConfig, LossConfig, TrainConfig]:
    """The configs of a training phase: model, its loss (finetune: the `loss` section;
    pretrain: `pretrain.loss`), and its recipe joined by the runtime's device and precision."""
    model = config_from_dict(ModelConfig, params["model"], "model")
    recipe = dict(params[phase])
    if phase == "pretrain":
        for key in PRETRAIN_OWN_KEYS:
            recipe.pop(key, None)
        loss = loss_config(params["pretrain"].get("loss", {}), "pretrain.loss", model.maxdisp)
    else:
        loss = loss_config(params["loss"], "loss", model.maxdisp)
    runtime = runtime_settings(params)
    recipe = train_config(recipe, phase, runtime)
    try:  # the batch each training process takes: checked here, before torchrun launches any
        process_batch_size(recipe, runtime.processes)
    except ValueError as error:
        raise ConfigError(f"params section '{phase}': {error}") from None
    return model, loss, recipe


def init_weights(params: dict, phase: str, recipe: TrainConfig) -> Path | None:
    """The weights a phase starts from: finetune from the pretrained model; pretrain from
    pretrain.init_weights (null: from scratch). epochs 0 needs weights to keep."""
    if phase == "finetune":
        return PRETRAINED
    path = checked_value(params["pretrain"].get("init_weights"), str | None, "pretrain.init_weights")
    if path is not None and not Path(path).is_file():
        raise ConfigError(f"pretrain.init_weights: {path} not found (a checkpoint of this "
                          "project or of the original PSMNet; null trains from scratch)")
    if path is None and recipe.epochs == 0:
        raise ConfigError("pretrain.epochs is 0 (no pretraining) but pretrain.init_weights is "
                          "null: give the weights to start finetuning from")
    return None if path is None else Path(path)


def mask_source(recipe: TrainConfig, masks: MaskStore, reader, work_dir) -> dict:
    """The training dataset's mask arguments for `recipe.masks` (pipeline.engine.mask_sources).
    A depth-matched source's masks are drawn into work_dir, beside the checkpoint: a work file,
    drawn again (the same) at each start."""
    if recipe.masks == "oracle":
        return {"use_dataset_foreground": True}
    if recipe.masks in DEPTH_MATCHED_SOURCES:
        path = Path(work_dir) / "control_masks.h5"
        return {"masks": DepthMatchedMasks(masks, reader, recipe.seed, recipe.masks, path)}
    if recipe.masks == "shuffled":
        return {"masks": ShuffledMasks(masks, reader.ids, recipe.seed)}
    return {"masks": masks}


def run_training_phase(reader, masks_path, model_config: ModelConfig, train_config: TrainConfig,
                       loss_config: LossConfig, work_dir, logger: TrainingLogger | None = None,
                       init_weights=None, mask_settings=None) -> TrainingResult:
    """Train on `reader` with the vehicle masks cached at `masks_path`.

    mask_settings: attributes the cache must have been made with (e.g. score_threshold,
    mask_threshold, classes); a cache of other settings is refused (MaskCacheError). The
    content fingerprints of the images and the cache join the checkpoint's settings: a
    checkpoint in work_dir of the same settings and inputs is resumed; with one of other
    settings or inputs training starts over (that checkpoint stays until the first new epoch
    replaces it).
    """
    masks = MaskStore(masks_path).check(mask_settings, ids=reader.ids)
    started = time.perf_counter()
    inputs = training_inputs(reader, masks_path)
    print(f"fingerprinted {len(reader)} samples and the mask cache in "
          f"{time.perf_counter() - started:.1f} s")
    dataset = StereoTrainingDataset(reader, crop_size=train_config.crop, train=True,
                                    seed=train_config.seed,
                                    **mask_source(train_config, masks, reader, work_dir))
    def start_over(mismatch: CheckpointMismatchError) -> None:
        # the old checkpoint stays until the first new epoch replaces it: every mask entry is
        # read first, so that a damaged cache stops the run before it replaces a finished one
        if train_config.masks != "oracle":
            masks.check_entries(reader.ids)
        print(f"Starting this phase over: {mismatch.path} {mismatch.reason}.", flush=True)

    return train(model_config, train_config, loss_config, dataset, work_dir,
                 init_weights=init_weights, logger=logger, inputs=inputs, on_mismatch=start_over)


def main(phase: str) -> int:
    params = load_params()
    runtime = apply_runtime_settings(params)
    reader = dataset_reader(params["data"], phase, "train_split")
    model_config, loss_config_, train_config_ = phase_configs(params, phase)
    start_from = init_weights(params, phase, train_config_)
    if runtime.processes > 1 and not launched_with_torchrun():
        # every setting checked above, in this process: the launched ones train
        command = torchrun_command([__file__, phase], runtime.nproc_per_node, runtime.nnodes,
                                   runtime.rendezvous, run_id=f"lrstereo-{phase}")
        print(f"launching {runtime.processes} training processes: {' '.join(command[1:])}",
              flush=True)
        if runtime.nnodes > 1:  # the launch waits for the others: say for whom and how long
            print(f"waiting up to {RENDEZVOUS_TIMEOUT_S} s at {runtime.rendezvous} "
                  f"(runtime.rendezvous) for the other {runtime.nnodes - 1} machine(s) of "
                  "runtime.nnodes to run this stage with the same params", flush=True)
        code = subprocess.run(command, check=False).returncode
        if code != 0 and runtime.nnodes > 1:
            print(f"{phase}: the training processes ended with exit status {code}; with "
                  f"runtime.nnodes {runtime.nnodes}, check that every machine runs this stage "
                  f"and reaches {runtime.rendezvous} (torchrun's lines above say which it was)",
                  file=sys.stderr)
        return code
    masks = mask_settings(params)
    # the cache must have been made with today's masks settings (the masks stage records them)
    expected_masks = {"score_threshold": masks.score_threshold,
                      "mask_threshold": masks.mask_threshold, "classes": list(masks.classes)}
    work_dir, results = Path("models") / phase, Path("results") / phase
    result = run_training_phase(reader, f"data/masks/{phase}.h5", model_config, train_config_,
                                loss_config_, work_dir, logger=DVCLiveLogger(work_dir / "live"),
                                init_weights=start_from, mask_settings=expected_masks)
    if result.world_size == 1 or launched_rank() == 0:
        publish_log(work_dir / "live", results / "live")
        # the wall time is not a result: it goes beside the checkpoint, outside DVC, so that
        # the metrics' bytes (and dvc.lock) repeat from run to run
        metrics = result.summary()
        write_json(work_dir / "timing.json", {"seconds": metrics.pop("seconds"),
                                              "steps": metrics["steps"]})
        write_json(results / "metrics.json", metrics)
    return 0


def launched_rank() -> int:
    """This process's rank under torchrun (0 alone writes the stage's outputs)."""
    return int(os.environ.get("RANK", "0"))


def publish_log(work_log: Path, published: Path) -> None:
    """The finished phase's DVCLive log, copied from its work folder to the stage's output."""
    if published.exists():
        shutil.rmtree(published)
    shutil.copytree(work_log, published)


if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in PHASES:
        sys.exit(f"usage: python stages/train.py {{{'|'.join(PHASES)}}}")
    sys.exit(exit_code_of(lambda: main(sys.argv[1]), f"stage {sys.argv[1]}"))
