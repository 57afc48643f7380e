"""The ablations' sgbm part: OpenCV's StereoSGBM on the finetuning set's validation split,
scored by `lrstereo evaluate`, into results/ablation/<recipe>/sgbm/ (no DVC experiment: it
trains nothing)."""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path

import yaml


def run_sgbm(project: Path, folder: Path, parts: list[str]) -> None:
    if "sgbm" not in parts:
        return
    out = folder / "sgbm"
    if (out / "evaluate.json").is_file():
        print("study: sgbm: done before, skipped")
        return
    data = yaml.safe_load((project / "params.yaml").read_text())["data"]["finetune"]
    split = ["--split", data["val_split"]] if data.get("val_split") else []
    with tempfile.TemporaryDirectory() as predictions:
        for command in (["lrstereo", "sgbm", "--root", data["root"], *split, "--out", predictions],
                        ["lrstereo", "evaluate", "--pred", predictions, "--gt", data["root"],
                         *split, "--out", str(out / "evaluate.json")]):
            if subprocess.run(command, cwd=project, check=False).returncode != 0:
                raise SystemExit("study: sgbm failed (see above)")
