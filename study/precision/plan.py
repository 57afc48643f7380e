"""The precision study as experiments: the whole training (pretrain and finetune) and
evaluation at each runtime.precision, from the same seeds, so that each bf16 run is paired with
its fp32 run. It runs outside the portable mode, which computes in fp32 only."""

from __future__ import annotations

from study.layout import run_name

RECIPE = "default"
PARTS = ("precision",)
PRECISIONS = ("fp32", "bf16")


def experiments(parts, seeds, folder=None) -> list[tuple[str, dict[str, object]]]:
    """(name, overrides) of each seed's run at each precision."""
    if "precision" not in parts:
        return []
    return [(run_name(precision, seed),
             {"runtime.precision": precision, "runtime.portable": False,
              "pretrain.seed": seed, "finetune.seed": seed})
            for seed in seeds for precision in PRECISIONS]
