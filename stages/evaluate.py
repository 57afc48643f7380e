"""Stage evaluate: full-image inference on the finetuning set's validation split.

The finetuned model's metrics (the structure of `lrstereo evaluate`) go to
results/evaluate/metrics.json; the pretrained model is scored the same way under
results/evaluate/pretrained/, so the value of finetuning shows in `dvc metrics show`.

fg/bg: by the dataset's own vehicle annotation (KITTI's obj_map) where the validation samples
have one, else by the finetuning set's mask cache (data/masks/finetune.h5, stage masks@finetune).
"""

import sys
from pathlib import Path

from portable_start import start_pinned_if_portable

start_pinned_if_portable(__name__)  # before torch and numpy load: their imports paid once

from stage_params import apply_runtime_settings, dataset_reader, eval_settings, load_params

from pipeline.engine.model_evaluation import evaluate_model
from pipeline.engine.model_loading import load_model
from pipeline.errors import exit_code_of
from pipeline.masks.store import foreground_masks
from pipeline.output_files import write_json
from pipeline.runtime import resolve_device

RESULTS = Path("results/evaluate")
MASKS = Path("data/masks/finetune.h5")
MODELS = {"finetuned": (Path("models/finetune/model.pt"), RESULTS),
          "pretrained": (Path("models/pretrain/model.pt"), RESULTS / "pretrained")}


def depth_bin_rows(metrics: dict, include_open_bin: bool = False) -> list[dict]:
    """Depth EPE (m) per bin as rows {"bin": "0-10", "all": .., "fg": .., "bg": ..}: the
    depth_bins plot of dvc.yaml.

    The open last bin ("80-inf") is left out unless include_open_bin: the paper's tables stop
    at 80 m. A value is None where a bin holds no pixel of that group.
    """
    rows = []
    for name, value in metrics["depth_epe"].items():
        if name.endswith("-inf") and not include_open_bin:
            continue
        rows.append({
            "bin": name,
            "all": value,
            "fg": metrics["depth_epe_fg"][name],
            "bg": metrics["depth_epe_bg"][name],
        })
    return rows


def main() -> int:
    params = load_params()
    runtime = apply_runtime_settings(params)
    settings = eval_settings(params)
    reader = dataset_reader(params["data"], "finetune", "val_split", occluded=settings.occluded)
    masks, foreground_line = foreground_masks(MASKS, reader)
    print(f"evaluate: {foreground_line}")
    device = resolve_device(runtime.device)
    for name, (weights, out_dir) in MODELS.items():
        print(f"evaluate: {name} model {weights} on {len(reader)} images")
        model, _ = load_model(weights, device)
        metrics = evaluate_model(model, reader, out_dir, depth_edges=settings.depth_edges,
                                 device=device, num_visualisations=settings.visualisations,
                                 masks=masks, precision=runtime.precision)
        write_json(out_dir / "metrics.json", metrics)
        if name == "finetuned":
            write_json(RESULTS / "depth_bins.json", depth_bin_rows(metrics))
    return 0


if __name__ == "__main__":
    sys.exit(exit_code_of(main, "stage evaluate"))
