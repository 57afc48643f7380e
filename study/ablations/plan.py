"""The paper's ablations as experiments: their parts, each run's name and params.yaml overrides
(the run layout and names: study.layout)."""

from __future__ import annotations

from study.layout import LAMBDA_GRID, PAPER_LAMBDA, lambda_name, run_name

# the recipe of the paper's ablations of record (docs/RESULTS-benchmark-long.md)
RECIPE = "benchmark-long"
PARTS = ("variants", "depth", "lambda", "sweep", "sgbm")
# the sweep of the loss's depth range (m) and weight: does the far-range trade-off flatten?
SWEEP = ({"loss.beta": 0.3}, {"loss.beta": 3.0}, {"loss.depth_max": 200.0})
# the variant every paired difference is taken against
BASELINE = "disp"


def sweep_name(change: dict[str, object], seed: int) -> str:
    """fgbg-l06-beta03-seed0 for {"loss.beta": 0.3}: the run name of a sweep setting."""
    (key, value), = change.items()
    setting = f"{key.split('.')[1].replace('_', '')}{value:g}".replace(".", "")
    return run_name(f"{lambda_name(PAPER_LAMBDA)}-{setting}", seed)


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


def experiments(parts, seeds, folder=None) -> list[tuple[str, dict[str, object]]]:
    """(name, overrides) of every DVC experiment of `parts`, in running order; the parts
    other than variants run with the first seed only (sgbm is no experiment: before_queue)."""
    first = seeds[0]
    planned = []
    if "variants" in parts:
        for seed in seeds:
            for variant, loss in PAIRED_VARIANTS.items():
                planned.append((run_name(variant, seed), {**loss, "finetune.seed": seed}))
    if "depth" in parts:
        planned.append((run_name("depth", first),
                        {"loss.variant": "depth", "finetune.seed": first}))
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
    return planned
