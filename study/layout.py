"""What every study shares: where a recipe's runs live, what a finished run's folder holds, and
how a run is named.

`python scripts/studies.py run` exports each finished experiment into
results/ablation/<recipe>/<run>/ (study.runner) and the pages find each run there under the name
made here, so a name is made in one place only.
"""

from __future__ import annotations

from pathlib import Path

# where the runs' records live, relative to the project: results/ablation/<recipe>/<run>/
RESULTS = Path("results") / "ablation"
# the lambdas the studies try, and the paper's
LAMBDA_GRID = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
PAPER_LAMBDA = 0.6
# files of a finished experiment's workspace copied into its results folder
EXPORTS = {
    "evaluate.json": "results/evaluate/metrics.json",
    "finetune.json": "results/finetune/metrics.json",
    "pretrain.json": "results/pretrain/metrics.json",
    "finetune_loss.tsv": "results/finetune/live/plots/metrics/train/loss.tsv",
    # L_disp's mean over each epoch: the convergence check of docs/RESULTS-<recipe>.md
    "finetune_disp_per_epoch.tsv": "results/finetune/live/plots/metrics/epoch/disp.tsv",
    # the run's pretrained model on the validation images (the decisive study's runs each
    # pretrain their own; the paper's ablations share one, also kept in pretrained/)
    "pretrained_evaluate.json": "results/evaluate/pretrained/metrics.json",
    "pretrain_loss.tsv": "results/pretrain/live/plots/metrics/train/loss.tsv",
    "pretrain_disp_per_epoch.tsv": "results/pretrain/live/plots/metrics/epoch/disp.tsv",
}
# the error map of the first validation image, kept per run for the report's pictures
ERROR_MAP = ("results/evaluate/images", "_error.png")
# the pretrained model's, once per recipe (every experiment of a recipe shares it)
PRETRAINED_EXPORTS = {
    "evaluate.json": "results/evaluate/pretrained/metrics.json",
    "pretrain.json": "results/pretrain/metrics.json",
    "pretrain_loss.tsv": "results/pretrain/live/plots/metrics/train/loss.tsv",
    "pretrain_disp_per_epoch.tsv": "results/pretrain/live/plots/metrics/epoch/disp.tsv",
}


def results_folder(project: Path, recipe: str) -> Path:
    """The folder of a recipe's runs in the project at `project`."""
    return project / RESULTS / recipe


# --- names -------------------------------------------------------------------------------------

def run_name(variant: str, seed: int) -> str:
    """disp-seed0: the run of a variant (disp, disp-depth, fgbg-l06, ...) with one seed."""
    return f"{variant}-seed{seed}"


def seed_of(name: str, variant: str) -> int | None:
    """The seed of `variant`'s run called `name` (None when `name` is no run of `variant`)."""
    prefix = f"{variant}-seed"  # run_name's, up to the seed
    rest = name[len(prefix):]
    return int(rest) if name.startswith(prefix) and rest.isdigit() else None


def lambda_name(lam: float) -> str:
    """fgbg-l06 for 0.6: the variant L_disp + lambda fg/bg at one lambda."""
    return f"fgbg-l{lam:g}".replace(".", "")
