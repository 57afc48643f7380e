"""The paper's ablations as experiments: their parts, each run's name and params.yaml
overrides, and what a finished run's folder under results/ablation/<recipe>/ holds.

`python scripts/studies.py run` runs what `experiments` plans (study.runner); the reports find
each run under the name given here, so a name is made in one place only.
"""

from __future__ import annotations

from pathlib import Path

# where the runs' records live, relative to the project: results/ablation/<recipe>/<run>/
RESULTS = Path("results") / "ablation"
# the recipe of the paper's ablations of record (docs/RESULTS-benchmark-long.md)
DEFAULT_RECIPE = "benchmark-long"
PARTS = ("variants", "depth", "lambda", "sweep", "sgbm", "precision")
# what scripts/studies.py runs without --parts: the paper's ablations (precision is the speed
# issue's question, run on its own recipe: `--recipe default --parts precision`)
DEFAULT_PARTS = ("variants", "depth", "lambda", "sweep", "sgbm")
# the precision part: the whole training (pretrain and finetune) and evaluation at each
# runtime.precision, from the same seeds, so each bf16 run is paired with its fp32 run
PRECISIONS = ("fp32", "bf16")
LAMBDA_GRID = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
PAPER_LAMBDA = 0.6
# the sweep of the loss's depth range (m) and weight: does the far-range trade-off flatten?
SWEEP = ({"loss.beta": 0.3}, {"loss.beta": 3.0}, {"loss.depth_max": 200.0})
# the variant every paired difference is taken against
BASELINE = "disp"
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


def sweep_name(change: dict[str, object], seed: int) -> str:
    """fgbg-l06-beta03-seed0 for {"loss.beta": 0.3}: the run name of a sweep setting."""
    (key, value), = change.items()
    setting = f"{key.split('.')[1].replace('_', '')}{value:g}".replace(".", "")
    return run_name(f"{lambda_name(PAPER_LAMBDA)}-{setting}", seed)


# --- overrides ---------------------------------------------------------------------------------

def fgbg(lam: float) -> dict[str, object]:
    """The overrides of L_disp + lambda fg/bg at `lam`."""
    return {"loss.variant": "disp+fgbg", "loss.lambda": lam}


# the variants part: run once per seed, so that each is paired with L_disp of its seed
PAIRED_VARIANTS = {
    BASELINE: {"loss.variant": "disp"},
    "disp-depth": {"loss.variant": "disp+depth"},
    lambda_name(PAPER_LAMBDA): fgbg(PAPER_LAMBDA),
}


# the variants' names in the paper's terms
LABELS = {BASELINE: "L_disp", "depth": "L_depth", "disp-depth": "L_disp + L_depth",
          lambda_name(PAPER_LAMBDA): f"L_disp + lambda fg/bg (lambda {PAPER_LAMBDA:g})"}


# --- the plan ----------------------------------------------------------------------------------

def experiments(parts, seeds) -> list[tuple[str, dict[str, object]]]:
    """(name, overrides) of every DVC experiment of `parts`, in running order; the parts
    other than variants and precision run with the first seed only."""
    first = seeds[0]
    planned = []
    if "variants" in parts:
        for seed in seeds:
            for variant, loss in PAIRED_VARIANTS.items():
                planned.append((run_name(variant, seed), {**loss, "finetune.seed": seed}))
    if "depth" in parts:
        planned.append((run_name("depth", first), {"loss.variant": "depth", "finetune.seed": first}))
    if "lambda" in parts:
        for lam in LAMBDA_GRID:
            # lambda 0.6 is the variants part's run when that part is planned too
            if lam != PAPER_LAMBDA or "variants" not in parts:
                planned.append((run_name(lambda_name(lam), first),
                                {**fgbg(lam), "finetune.seed": first}))
    if "sweep" in parts:
        for change in SWEEP:
            planned.append((sweep_name(change, first),
                            {**fgbg(PAPER_LAMBDA), **change, "finetune.seed": first}))
    if "precision" in parts:
        for seed in seeds:
            for precision in PRECISIONS:
                planned.append((run_name(precision, seed),
                                {"runtime.precision": precision, "runtime.portable": False,
                                 "pretrain.seed": seed,
                                 "finetune.seed": seed}))
    return planned


def only(planned, names) -> list[tuple[str, dict[str, object]]]:
    """The planned runs called one of `names`; ValueError naming those that are not planned."""
    unknown = sorted(set(names) - {name for name, _ in planned})
    if unknown:
        raise ValueError(" ".join(unknown))
    return [(name, overrides) for name, overrides in planned if name in names]
