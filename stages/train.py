"""Stages pretrain and finetune: train PSMNet on one phase's data (`python stages/train.py PHASE`).

pretrain starts from scratch on data.pretrain (as the paper pretrains on DrivingStereo);
finetune starts from the pretrained weights on data.finetune's train split (KITTI 2015).
Each reads params: data, model, runtime and its own section (pretrain or finetune). Finetuning
trains with the loss section; pretraining with its own pretrain.loss, so that an experiment on
the loss (`dvc exp run -S loss.lambda=...`) can reuse one pretrained model.
"""

import json
import sys
from pathlib import Path

import yaml

from pipeline.datasets import reader_from_section
from pipeline.engine.phase import phase_configs, run_training_phase
from pipeline.engine.trainer import read_train_summary

INIT_WEIGHTS = {"pretrain": None, "finetune": Path("models/pretrain/model.pt")}


def main(phase: str) -> int:
    params = yaml.safe_load(Path("params.yaml").read_text())
    data = params["data"][phase]
    reader = reader_from_section(data, "train_split")
    recipe = dict(params[phase])
    loss, loss_section = ((recipe.pop("loss"), "pretrain.loss") if phase == "pretrain"
                          else (params["loss"], "loss"))
    model_config, loss_config, train_config = phase_configs(
        params["model"], loss, recipe, params["runtime"], loss_section)
    work_dir, results = Path("models") / phase, Path("results") / phase
    run_training_phase(reader, f"data/masks/{phase}.h5", model_config, train_config, loss_config,
                       work_dir, live_dir=results / "live", init_weights=INIT_WEIGHTS[phase])
    results.mkdir(parents=True, exist_ok=True)
    (results / "metrics.json").write_text(json.dumps(read_train_summary(work_dir), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in INIT_WEIGHTS:
        sys.exit(f"usage: python stages/train.py {{{'|'.join(INIT_WEIGHTS)}}}")
    sys.exit(main(sys.argv[1]))
