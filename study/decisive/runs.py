"""The decisive study's runs keyed by (pretraining seed, finetuning seed), as study.statistics
pairs them."""

from __future__ import annotations

from study.decisive.plan import (
    FINETUNE_SEEDS,
    TUNING_SEEDS,
    main_name,
    planned_pretrain_seeds,
    tuning_variant,
)
from study.layout import PAPER_LAMBDA, run_name
from study.runs import records_by_key

# every pretraining seed of the decisive study, all rounds (lambda 0.6 runs from each)
DECISIVE_PRETRAIN_SEEDS = planned_pretrain_seeds(PAPER_LAMBDA)


def seed_pair_names(variant: str, sparse: bool = False) -> dict[tuple[int, int], str]:
    """(pretraining seed, finetuning seed) -> the run name of `variant` in the decisive study."""
    return {(p, f): main_name(variant, p, f, sparse)
            for p in DECISIVE_PRETRAIN_SEEDS for f in FINETUNE_SEEDS}


def tuning_names(lam: float | None, reference: str | None = None) -> dict[tuple[int, int], str]:
    """(pretraining seed, finetuning seed) -> the run name of the tuning split's runs of one
    lambda (or the reference variant `reference`)."""
    return {(p, f): run_name(tuning_variant(lam, reference, p), f)
            for p in TUNING_SEEDS for f in FINETUNE_SEEDS}


def by_seed_pair(study: dict, variant: str, sparse: bool = False,
                 record: str = "metrics") -> dict[tuple[int, int], dict]:
    """(pretraining seed, finetuning seed) -> `record` of `variant`'s finished runs of the
    decisive study (one variant's runs: for pairs, paired_records)."""
    return records_by_key(study, seed_pair_names(variant, sparse), record)


def tuning_by_seed_pair(study: dict, lam: float | None,
                        reference: str | None = None) -> dict[tuple[int, int], dict]:
    """(pretraining seed, finetuning seed) -> metrics of the tuning runs of one lambda (or the
    reference variant `reference`), over the pretraining seeds the tuning ran from."""
    return records_by_key(study, tuning_names(lam, reference))
