"""The decisive study's plan: does the fg/bg split help through the masks' semantics, or is it a
reweighting of pixels? (scripts/ablation.py --profile decisive --parts decisive)

Unlike the paper's ablations (study.experiments), every loss variant is PRETRAINED with its own
loss and then finetuned with it, as the paper does, from several pretraining seeds:

- tuning: lambda is picked on a held-out part of the 160 training pairs (train on
  data/splits/kitti2015_tune_train.txt, score on kitti2015_tune.txt), never on the validation
  images. Each lambda of the grid, and L_disp and L_disp + L_depth for reference, finetunes from
  one pretraining with the unsplit depth loss (neutral between the lambdas), 3 finetuning seeds.
  The chosen lambda is the grid's lowest mean D1 (all pixels) on the tuning split: the
  criterion of the paper's lambda figure.
- main: L_disp, L_disp + L_depth, and L_disp + fg/bg at the chosen lambda, each pretrained from
  PRETRAIN_SEEDS and finetuned from FINETUNE_SEEDS on the 160 training pairs, scored on the 40
  validation pairs.
- controls: the fg/bg loss at the chosen lambda with the oracle's masks (the dataset's own
  vehicles) and with depth-matched masks (random pixels of the image, as many and at the same
  true depths as the detector's mask marks: its reweighting without its semantics), pretrained
  and finetuned like the main variants (pipeline.engine.mask_sources; the shuffled source, another
  image's mask, is not a control here: its pixels lie at other depths than vehicles do).
- sparse: the main variants' pretrained models finetuned and scored on LiDAR-like sparse ground
  truth (synth.finetune.sparse), beside the dense one.

Runs that share a pretraining are planned one after another, so that it is trained once (a DVC
experiment reruns the pretrain stage whenever its params differ from the previous run's).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from study.experiments import LAMBDA_GRID, PAPER_LAMBDA, lambda_name, run_name, with_profile

# the parts, as scripts/ablation.py --parts names them
PARTS = ("tuning", "main", "controls", "sparse")
PRETRAIN_SEEDS = (0, 1)
FINETUNE_SEEDS = (0, 1, 2)
TUNING_SPLIT = {"data.finetune.train_split": "data/splits/kitti2015_tune_train.txt",
                "data.finetune.val_split": "data/splits/kitti2015_tune.txt"}
# the variant whose pretraining the tuning runs finetune from
TUNING_PRETRAINED = "disp-depth"
# lambda's criterion on the tuning split: (metric, group) of evaluate.json, lower is better
SELECTION = ("d1", "all")
MASK_CONTROLS = ("oracle", "depth-matched")
MAIN_VARIANTS = ("disp", "disp-depth", "fgbg")
CONTROL_VARIANTS = tuple(f"fgbg-{source}" for source in MASK_CONTROLS)
SPARSE = {"synth.finetune.sparse": True}


def loss_of(variant: str, lam: float | None) -> dict[str, object]:
    """A variant's loss as `loss.*` overrides (finetuning), and its mask source."""
    if variant == "disp":
        return {"variant": "disp"}
    if variant == "disp-depth":
        return {"variant": "disp+depth"}
    source = variant.removeprefix("fgbg").removeprefix("-") or "detector"
    return {"variant": "disp+fgbg", "lambda": lam, "masks": source}


def pretraining(variant: str, lam: float | None, seed: int) -> dict[str, object]:
    """The overrides of `variant`'s own pretraining from `seed`."""
    loss = loss_of(variant, lam)
    masks = loss.pop("masks", "detector")
    overrides = {f"pretrain.loss.{key}": value for key, value in loss.items()}
    return {**overrides, "pretrain.masks": masks, "pretrain.seed": seed}


def finetuning(variant: str, lam: float | None, seed: int) -> dict[str, object]:
    """The overrides of finetuning `variant` from `seed`."""
    loss = loss_of(variant, lam)
    masks = loss.pop("masks", "detector")
    return {**{f"loss.{key}": value for key, value in loss.items()}, "finetune.masks": masks,
            "finetune.seed": seed}


def main_name(variant: str, pretrain_seed: int, finetune_seed: int, sparse: bool = False) -> str:
    """fgbg-p1-seed2: `variant` pretrained from seed 1, finetuned from seed 2 (-sparse-: on
    sparse ground truth)."""
    return run_name(f"{variant}-p{pretrain_seed}{'-sparse' if sparse else ''}", finetune_seed)


def pictured(name: str) -> bool:
    """Whether the report shows the error map of run `name`: the main and control runs of the
    first seed pair, dense ground truth (the same validation image across variants)."""
    return name.endswith(f"-p{PRETRAIN_SEEDS[0]}-seed{FINETUNE_SEEDS[0]}")


def tuning_variant(lam: float | None, reference: str | None = None) -> str:
    """tune-fgbg-l02 (a lambda of the grid) or tune-disp (a reference line)."""
    return f"tune-{reference}" if reference else f"tune-{lambda_name(lam)}"


def tuning_runs(finetune_seeds=FINETUNE_SEEDS) -> list[tuple[str, dict[str, object]]]:
    """(name, overrides) of the tuning runs, all from TUNING_PRETRAINED's first pretraining."""
    base = {**pretraining(TUNING_PRETRAINED, None, PRETRAIN_SEEDS[0]), **TUNING_SPLIT}
    runs = []
    for seed in finetune_seeds:
        for reference in ("disp", "disp-depth"):
            runs.append((run_name(tuning_variant(None, reference), seed),
                         {**base, **finetuning(reference, None, seed)}))
        for lam in LAMBDA_GRID:
            runs.append((run_name(tuning_variant(lam), seed),
                         {**base, **finetuning("fgbg", lam, seed)}))
    return runs


def chosen_lambda(folder: Path, finetune_seeds=FINETUNE_SEEDS) -> float | None:
    """The grid's lambda of lowest mean SELECTION over the tuning runs in `folder` (a profile's
    results folder); None until every tuning run of the grid has finished."""
    metric, group = SELECTION
    means = {}
    for lam in LAMBDA_GRID:
        values = []
        for seed in finetune_seeds:
            path = folder / run_name(tuning_variant(lam), seed) / "evaluate.json"
            if not (path.parent / "run.json").is_file():
                return None
            values.append(json.loads(path.read_text())[metric][group])
        means[lam] = sum(values) / len(values)
    return min(LAMBDA_GRID, key=lambda lam: (means[lam], lam))


def experiments(parts, lam: float | None, pretrain_seeds=PRETRAIN_SEEDS,
                finetune_seeds=FINETUNE_SEEDS) -> list[tuple[str, dict[str, object]]]:
    """(name, overrides) of the study's runs in running order, grouped by pretraining. Runs of
    the fg/bg variants need the chosen lambda: they are planned only once `lam` is known."""
    planned = []
    variants = [v for v in MAIN_VARIANTS if "main" in parts or "sparse" in parts]
    variants += list(CONTROL_VARIANTS) if "controls" in parts else []
    # the tuning's pretraining first, its finetunings next to it
    variants.sort(key=lambda v: v != TUNING_PRETRAINED)
    for pretrain_seed in pretrain_seeds:
        for variant in variants:
            if variant.startswith("fgbg") and lam is None:
                continue
            base = pretraining(variant, lam, pretrain_seed)
            if "tuning" in parts and variant == TUNING_PRETRAINED and \
                    pretrain_seed == PRETRAIN_SEEDS[0]:
                planned += tuning_runs(finetune_seeds)
            if "main" in parts or variant in CONTROL_VARIANTS:
                planned += [(main_name(variant, pretrain_seed, seed),
                             {**base, **finetuning(variant, lam, seed)})
                            for seed in finetune_seeds]
            if "sparse" in parts and variant in MAIN_VARIANTS:
                planned += [(main_name(variant, pretrain_seed, seed, sparse=True),
                             {**base, **finetuning(variant, lam, seed), **SPARSE})
                            for seed in finetune_seeds]
    if "tuning" in parts and not any(name.startswith("tune-") for name, _ in planned):
        planned = tuning_runs(finetune_seeds) + planned
    return planned


# --- cost ----------------------------------------------------------------------------------------

def training_steps(planned, params: dict, pairs_of) -> tuple[int, int]:
    """(pretraining steps, finetuning steps) that `planned` trains, each pretraining counted
    once per block of runs that share it (as they run). Settings are read from `planned`'s
    overrides (the profile's among them) over `params`; pairs_of(split or None) -> the number
    of training pairs it lists (None: the whole pretraining set)."""
    def value(overrides, key):
        section, *rest = key.split(".")
        found = params[section]
        for part in rest:
            found = found[part]
        return overrides.get(key, found)

    pretrain_steps = finetune_steps = 0
    previous = None
    for _, overrides in planned:
        pretraining = sorted((k, str(v)) for k, v in overrides.items() if k.startswith("pretrain."))
        if pretraining != previous:
            pretrain_steps += value(overrides, "pretrain.epochs") * math.ceil(
                pairs_of(value(overrides, "data.pretrain.train_split"))
                / value(overrides, "pretrain.batch_size"))
            previous = pretraining
        finetune_steps += value(overrides, "finetune.epochs") * math.ceil(
            pairs_of(value(overrides, "data.finetune.train_split"))
            / value(overrides, "finetune.batch_size"))
    return pretrain_steps, finetune_steps


@dataclass(frozen=True)
class Estimate:
    """What a plan trains and how long that takes at measured seconds per step."""

    runs: int
    pretrain_steps: int
    finetune_steps: int
    pretrain_rate: float   # s per step
    finetune_rate: float

    @property
    def hours(self) -> float:
        return (self.pretrain_steps * self.pretrain_rate
                + self.finetune_steps * self.finetune_rate) / 3600

    def __str__(self) -> str:
        return (f"{self.runs} runs: {self.pretrain_steps} pretraining steps at "
                f"{self.pretrain_rate:.3f} s, {self.finetune_steps} finetuning steps at "
                f"{self.finetune_rate:.3f} s (the default run's): {self.hours:.1f} h of training")


def estimate(project: Path, profile: dict[str, object], parts=PARTS, names=None) -> Estimate:
    """The training cost of the study's runs (`parts`, or the runs called `names`) on
    project's params.yaml with a profile's (flattened) overrides, at the seconds per step of
    the project's default run (results/<phase>/metrics.json: the same model and crops). The
    fg/bg runs count at the paper's lambda while the tuning has chosen none (only their number
    matters). Not counted: the detector, the masks, evaluation and DVC's own time."""
    from pipeline.datasets.splits import read_split

    params = yaml.safe_load((project / "params.yaml").read_text())
    planned = with_profile(experiments(parts, PAPER_LAMBDA), profile)
    if names:
        planned = [(name, overrides) for name, overrides in planned if name in names]
    images = params["synth"]["pretrain"]["images"]
    pretrain_steps, finetune_steps = training_steps(
        planned, params, lambda split: images if split is None else len(read_split(project / split)))
    rates = {}
    for phase in ("pretrain", "finetune"):
        record = json.loads((project / "results" / phase / "metrics.json").read_text())
        rates[phase] = record["seconds"] / record["steps"]
    return Estimate(len(planned), pretrain_steps, finetune_steps, rates["pretrain"],
                    rates["finetune"])
