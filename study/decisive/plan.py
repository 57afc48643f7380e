"""The decisive study's plan: which runs, with which overrides, in which order
(`python scripts/studies.py run --recipe decisive --parts decisive`).

Unlike the paper's ablations (study.ablations.plan), every loss variant is pretrained with its
own loss and masks and then finetuned with them, from several pretraining seeds. The page's
"Design" says what each round asks; its parts:

- first round: tuning (lambda chosen on a held-out part of the training pairs, never on the
  validation images), main (the main variants at that lambda), controls (the oracle's and the
  depth-matched-any masks), sparse (the main variants on LiDAR-like sparse ground truth).
- second round: weighted (the mask sources at lambda 0.6), seed2 (a third pretraining seed),
  fg-lambda (the mask sources at the tuning's lambda of lowest mean D1 fg, where it is new).
- third round: power (the mask sources and L_disp + L_depth at lambda 0.6 from POWER_SEEDS,
  finetuned once, in the portable mode: one compute class on every CPU kind). Six seeds: the
  most the budget buys by `studies.py estimate --parts power` (11.6 h of a 2-core CPU at the
  default run's step, which leaves out evaluation and DVC: a run alone on the CPU takes a few
  minutes more than its share, the page's Cost gives what the runs took), against
  3 and 4 that D1 fg's detector - control and oracle - control would need (the page's "Seeds
  needed"); oracle - detector (8) may stay not shown.

Runs that share a pretraining are planned one after another, so that it is trained once (a DVC
experiment reruns the pretrain stage whenever its params differ from the previous run's).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from study.layout import LAMBDA_GRID, PAPER_LAMBDA, lambda_name, run_name
from study.recipes import with_recipe

# the parts, as `python scripts/studies.py --parts` names them
FIRST_ROUND = ("tuning", "main", "controls", "sparse")
SECOND_ROUND = ("weighted", "seed2", "fg-lambda")
THIRD_ROUND = ("power",)
PARTS = FIRST_ROUND + SECOND_ROUND + THIRD_ROUND
PRETRAIN_SEEDS = (0, 1)  # the first round's
THIRD_SEED = 2
FINETUNE_SEEDS = (0, 1, 2)
TUNING_SEEDS = (PRETRAIN_SEEDS[0], THIRD_SEED)  # the pretrainings the tuning runs from
# the third round's pretraining seeds, each finetuned once, in the portable mode
POWER_SEEDS = (3, 4, 5, 6, 7, 8)
POWER_VARIANTS = ("fgbg", "fgbg-oracle", "fgbg-background-matched-pooled", "disp-depth")
PORTABLE = {"runtime.portable": True}
TUNING_SPLIT = {"data.finetune.train_split": "data/splits/kitti2015_tune_train.txt",
                "data.finetune.val_split": "data/splits/kitti2015_tune.txt"}
# the variant whose pretraining the tuning runs finetune from (neutral between the lambdas)
TUNING_PRETRAINED = "disp-depth"
# lambda's criterion on the tuning split: (metric, group) of evaluate.json, lower is better
SELECTION = ("d1", "all")
# the fg-lambda part's criterion: D1 of the foreground (the paper's argument is about vehicles)
FG_SELECTION = ("d1", "fg")
FG_LABEL = "D1 fg"  # the same, as study.measures names it
MASK_CONTROLS = ("oracle", "depth-matched-any")
MAIN_VARIANTS = ("disp", "disp-depth", "fgbg")
CONTROL_VARIANTS = tuple(f"fgbg-{source}" for source in MASK_CONTROLS)
# the second round's comparison: the method's masks, perfect masks, masks without semantics
SEMANTIC_VARIANTS = ("fgbg", "fgbg-oracle", "fgbg-background-matched")
SPARSE = {"synth.finetune.sparse": True}


def loss_of(variant: str, lam: float | None) -> tuple[dict[str, object], str]:
    """A variant's loss as `loss.*` settings, and its mask source."""
    if variant == "disp":
        return {"variant": "disp"}, "detector"
    if variant == "disp-depth":
        return {"variant": "disp+depth"}, "detector"
    source = variant.removeprefix("fgbg").removeprefix("-") or "detector"
    return {"variant": "disp+fgbg", "lambda": lam}, source


def pretraining(variant: str, lam: float | None, seed: int) -> dict[str, object]:
    """The overrides of `variant`'s own pretraining from `seed`."""
    loss, masks = loss_of(variant, lam)
    return {**{f"pretrain.loss.{key}": value for key, value in loss.items()},
            "pretrain.masks": masks, "pretrain.seed": seed}


def finetuning(variant: str, lam: float | None, seed: int) -> dict[str, object]:
    """The overrides of finetuning `variant` from `seed`."""
    loss, masks = loss_of(variant, lam)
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


def tuning_variant(lam: float | None, reference: str | None = None,
                   pretrain_seed: int = PRETRAIN_SEEDS[0]) -> str:
    """tune-fgbg-l02 (a lambda of the grid) or tune-disp (a reference line), from the first
    pretraining seed; tune-p2-fgbg-l02 from pretraining seed 2."""
    tag = "" if pretrain_seed == PRETRAIN_SEEDS[0] else f"p{pretrain_seed}-"
    return f"tune-{tag}{reference}" if reference else f"tune-{tag}{lambda_name(lam)}"


def tuning_runs(pretrain_seed: int = PRETRAIN_SEEDS[0]) -> list[tuple[str, dict[str, object]]]:
    """(name, overrides) of the tuning runs: L_disp, L_disp + L_depth and each lambda of the
    grid, finetuned on the tuning split from TUNING_PRETRAINED's pretraining of
    `pretrain_seed`."""
    base = {**pretraining(TUNING_PRETRAINED, None, pretrain_seed), **TUNING_SPLIT}
    runs = []
    for seed in FINETUNE_SEEDS:
        for reference in ("disp", "disp-depth"):
            runs.append((run_name(tuning_variant(None, reference, pretrain_seed), seed),
                         {**base, **finetuning(reference, None, seed)}))
        for lam in LAMBDA_GRID:
            runs.append((run_name(tuning_variant(lam, pretrain_seed=pretrain_seed), seed),
                         {**base, **finetuning("fgbg", lam, seed)}))
    return runs


def tuning_means(folder: Path, criterion, pretrain_seeds) -> dict[float, float] | None:
    """Per lambda of the grid, the mean `criterion` (metric, group of evaluate.json) over the
    tuning runs in `folder` from `pretrain_seeds`; None until each of them has finished."""
    metric, group = criterion
    means = {}
    for lam in LAMBDA_GRID:
        values = []
        for pretrain_seed in pretrain_seeds:
            for seed in FINETUNE_SEEDS:
                run = folder / run_name(tuning_variant(lam, pretrain_seed=pretrain_seed), seed)
                if not (run / "run.json").is_file():
                    return None
                values.append(json.loads((run / "evaluate.json").read_text())[metric][group])
        means[lam] = sum(values) / len(values)
    return means


def best_lambda(means: dict[float, float] | None) -> float | None:
    """The lambda of the lowest mean (the lower lambda at a tie); None without means."""
    return None if means is None else min(LAMBDA_GRID, key=lambda lam: (means[lam], lam))


def chosen_lambda(folder: Path) -> float | None:
    """The first round's lambda: the grid's lowest mean D1 all over the tuning runs of the
    first pretraining seed; None until every one has finished."""
    return best_lambda(tuning_means(folder, SELECTION, PRETRAIN_SEEDS[:1]))


def fg_lambda(folder: Path) -> float | None:
    """The fg-lambda part's lambda: the lowest mean D1 fg over the tuning runs of TUNING_SEEDS;
    None until every one has finished."""
    return best_lambda(tuning_means(folder, FG_SELECTION, TUNING_SEEDS))


def lambda_variant(variant: str, lam: float) -> str:
    """fgbg-oracle-l06: an fg/bg variant at a lambda other than the chosen one."""
    return f"{variant}-{lambda_name(lam).removeprefix('fgbg-')}"


def pretraining_block(variant: str, lam: float | None, pretrain_seed: int,
                      finetune_seeds=FINETUNE_SEEDS, name: str | None = None,
                      sparse: bool = False, portable: bool = False) -> list[tuple[str, dict]]:
    """The finetunings of one pretraining of `variant`, its runs named after `name` (default
    the variant itself)."""
    base = pretraining(variant, lam, pretrain_seed)
    extra = {**(SPARSE if sparse else {}), **(PORTABLE if portable else {})}
    return [(main_name(name or variant, pretrain_seed, seed, sparse=sparse),
             {**base, **finetuning(variant, lam, seed), **extra}) for seed in finetune_seeds]


def second_round(parts, lam: float | None, fg_lam: float | None
                 ) -> list[tuple[str, dict[str, object]]]:
    """(name, overrides) of the second round's `parts` in running order: `lam` the first
    round's chosen lambda, `fg_lam` the fg-lambda part's (None: not yet known, that part
    waits)."""
    seeds = (*PRETRAIN_SEEDS, THIRD_SEED)

    def mask_sources_at(at: float) -> list[tuple[str, dict[str, object]]]:
        return [run for pretrain_seed in seeds for variant in SEMANTIC_VARIANTS
                for run in pretraining_block(variant, at, pretrain_seed,
                                             name=lambda_variant(variant, at))]

    planned = mask_sources_at(PAPER_LAMBDA) if "weighted" in parts else []
    if "seed2" in parts and lam is not None:
        # the tuning's pretraining first, its finetunings next to it
        planned += tuning_runs(THIRD_SEED)
        for variant in sorted(MAIN_VARIANTS, key=lambda v: v != TUNING_PRETRAINED):
            planned += pretraining_block(variant, lam, THIRD_SEED)
            planned += pretraining_block(variant, lam, THIRD_SEED, sparse=True)
        planned += pretraining_block("fgbg-oracle", lam, THIRD_SEED)
        for pretrain_seed in seeds:
            planned += pretraining_block("fgbg-background-matched", lam, pretrain_seed)
    if "fg-lambda" in parts and fg_lam is not None and fg_lam not in (lam, PAPER_LAMBDA):
        planned += mask_sources_at(fg_lam)
    return planned


def third_round(parts) -> list[tuple[str, dict[str, object]]]:
    """(name, overrides) of the power part: each variant's own pretraining from each of
    POWER_SEEDS, finetuned once, at lambda 0.6, in the portable mode."""
    if "power" not in parts:
        return []
    planned = []
    for pretrain_seed in POWER_SEEDS:
        for variant in POWER_VARIANTS:  # L_disp + L_depth's loss has no lambda
            name = lambda_variant(variant, PAPER_LAMBDA) if variant.startswith("fgbg") else None
            planned += pretraining_block(variant, PAPER_LAMBDA, pretrain_seed,
                                         FINETUNE_SEEDS[:1], name, portable=True)
    return planned


def planned_pretrain_seeds(lam: float) -> tuple[int, ...]:
    """The pretraining seeds the plan has for the mask sources at `lam`."""
    return (*PRETRAIN_SEEDS, THIRD_SEED, *(POWER_SEEDS if lam == PAPER_LAMBDA else ()))


def experiments(parts, lam: float | None, fg_lam: float | None = None
                ) -> list[tuple[str, dict[str, object]]]:
    """(name, overrides) of the study's runs in running order, grouped by pretraining: the
    first round's parts, then the second's and the third's. Runs of the fg/bg variants need
    the chosen lambda: they are planned only once `lam` is known."""
    planned = []
    variants = [v for v in MAIN_VARIANTS if "main" in parts or "sparse" in parts]
    variants += list(CONTROL_VARIANTS) if "controls" in parts else []
    # the tuning's pretraining first, its finetunings next to it
    variants.sort(key=lambda v: v != TUNING_PRETRAINED)
    for pretrain_seed in PRETRAIN_SEEDS:
        for variant in variants:
            if variant.startswith("fgbg") and lam is None:
                continue
            if "tuning" in parts and variant == TUNING_PRETRAINED and \
                    pretrain_seed == PRETRAIN_SEEDS[0]:
                planned += tuning_runs()
            if "main" in parts or variant in CONTROL_VARIANTS:
                planned += pretraining_block(variant, lam, pretrain_seed)
            if "sparse" in parts and variant in MAIN_VARIANTS:
                planned += pretraining_block(variant, lam, pretrain_seed, sparse=True)
    if "tuning" in parts and not any(name.startswith("tune-") for name, _ in planned):
        planned = tuning_runs() + planned
    return planned + second_round(parts, lam, fg_lam) + third_round(parts)


# --- cost ----------------------------------------------------------------------------------------

def training_steps(planned, params: dict, pairs_of) -> tuple[int, int]:
    """(pretraining steps, finetuning steps) that `planned` trains, a pretraining counted once
    per block of runs that share it (as they run). Settings are `planned`'s overrides over
    `params`; pairs_of(split or None: the whole pretraining set) -> its training pairs."""
    def value(overrides, key):
        section, *rest = key.split(".")
        found = params[section]
        for part in rest:
            found = found[part]
        return overrides.get(key, found)

    def steps(overrides, phase, split):
        return value(overrides, f"{phase}.epochs") * math.ceil(
            pairs_of(value(overrides, split)) / value(overrides, f"{phase}.batch_size"))

    pretrain_steps = finetune_steps = 0
    previous = None
    for _, overrides in planned:
        pretraining = sorted((k, str(v)) for k, v in overrides.items() if k.startswith("pretrain."))
        if pretraining != previous:
            pretrain_steps += steps(overrides, "pretrain", "data.pretrain.train_split")
            previous = pretraining
        finetune_steps += steps(overrides, "finetune", "data.finetune.train_split")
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


def seconds_per_step(project: Path, phase: str) -> float:
    """A phase's wall seconds per step on this machine: from the last run's timing beside its
    checkpoint (wall times are kept out of the metrics), else from a metrics file of before
    that change; ValueError naming the fix where neither has one."""
    for path in (project / "models" / phase / "timing.json",
                 project / "results" / phase / "metrics.json"):
        record = json.loads(path.read_text()) if path.is_file() else {}
        if record.get("seconds") and record.get("steps"):
            return record["seconds"] / record["steps"]
    raise ValueError(f"no timing of the {phase} stage on this machine: run `dvc repro {phase}` "
                     "once to measure its step")


def recorded_estimate(project: Path, recipe: dict[str, object], record: Path) -> Estimate | None:
    """The second round's estimate as made before it ran: its steps at the seconds per step
    recorded then (`record`: pretrain_rate_s, finetune_rate_s), whichever machine writes the
    page. None without the record."""
    if not record.is_file():
        return None
    rates = json.loads(record.read_text())
    return estimate(project, recipe, SECOND_ROUND,
                    rates=(rates["pretrain_rate_s"], rates["finetune_rate_s"]))


def estimate(project: Path, recipe: dict[str, object], parts=PARTS, names=None,
             rates: tuple[float, float] | None = None) -> Estimate:
    """The training cost of the runs of `parts` (or those called `names`) under a recipe's
    (flattened) overrides, at the default run's seconds per step on this machine, or at
    `rates` (pretraining, finetuning). The fg/bg runs count at the paper's lambda while the
    tuning has chosen none (only their number matters). Not counted: the detector, the masks,
    evaluation and DVC's own time."""
    from pipeline.datasets.splits import read_split

    params = yaml.safe_load((project / "params.yaml").read_text())
    planned = with_recipe(experiments(parts, PAPER_LAMBDA), recipe)
    if names:
        planned = [(name, overrides) for name, overrides in planned if name in names]
    images = params["synth"]["pretrain"]["images"]  # the pretraining set has no split file
    pretrain_steps, finetune_steps = training_steps(
        planned, params,
        lambda split: images if split is None else len(read_split(project / split)))
    pretrain_rate, finetune_rate = rates or (seconds_per_step(project, "pretrain"),
                                             seconds_per_step(project, "finetune"))
    return Estimate(len(planned), pretrain_steps, finetune_steps, pretrain_rate, finetune_rate)
