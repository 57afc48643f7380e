"""Stage evaluate: full-image inference on the finetuning set's validation split.

The finetuned model's metrics (the structure of `lrstereo evaluate`) go to
results/evaluate/metrics.json; the pretrained model is scored the same way under
results/evaluate/pretrained/, so the value of finetuning shows in `dvc metrics show`.
"""

import json
import sys
from pathlib import Path

import yaml

from pipeline.datasets import reader_from_section
from pipeline.engine.config import resolve_device
from pipeline.engine.evaluate import depth_bin_rows, evaluate_model
from pipeline.engine.predict import load_model

RESULTS = Path("results/evaluate")
MODELS = {"finetuned": (Path("models/finetune/model.pt"), RESULTS),
          "pretrained": (Path("models/pretrain/model.pt"), RESULTS / "pretrained")}


def write_json(path: Path, value) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(value, indent=2) + "\n")


def main() -> int:
    params = yaml.safe_load(Path("params.yaml").read_text())
    data, settings = params["data"]["finetune"], params["eval"]
    reader = reader_from_section(data, "val_split", occluded=settings["occluded"])
    device = resolve_device(params["runtime"]["device"])
    for name, (weights, out_dir) in MODELS.items():
        print(f"evaluate: {name} model {weights} on {len(reader)} images")
        model, _ = load_model(weights, device)
        metrics = evaluate_model(model, reader, out_dir, depth_edges=settings["depth_edges"],
                                 device=device, num_visualisations=settings["visualisations"])
        write_json(out_dir / "metrics.json", metrics)
        if name == "finetuned":
            write_json(RESULTS / "depth_bins.json", depth_bin_rows(metrics))
    return 0


if __name__ == "__main__":
    sys.exit(main())
