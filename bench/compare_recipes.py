"""Two single runs of the default profile, e.g. two recipes: their difference per measure, with
an interval from the seed spread of the precision study.

    python bench/compare_recipes.py CANDIDATE_EVALUATE_JSON [--baseline results/evaluate/metrics.json]
        [--study results/ablation/default] [--output bench/results/compare_recipes.json]

One run each side gives no spread of its own. The spread comes from the study's fp32 runs of
the default profile over seeds (`scripts/precision_report.py`'s seed spread, s with n - 1
degrees of freedom). Two runs that differ only by seed differ by s * sqrt(2) in standard
deviation, so the 95 % interval of candidate - baseline is the difference
+- t(n - 1) * s * sqrt(2). It assumes the seed spread of the study's machine and recipe holds
for these runs; "not shown" where the interval includes zero.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from study.analysis import MEASURES, T_QUANTILE_95, mean_sd, read_study, seeds_of

PROJECT = Path(__file__).resolve().parents[1]

SPREAD_VARIANT = "fp32"  # the study's runs named fp32-seed<N>


def compare(baseline: dict, candidate: dict, seed_runs: dict[int, dict]) -> list[dict]:
    rows = []
    quantile = T_QUANTILE_95[len(seed_runs) - 1]
    for label, measure in MEASURES.items():
        spread = mean_sd(seed_runs, measure)
        base, new = measure(baseline), measure(candidate)
        if spread is None or spread[1] is None or base is None or new is None:
            continue
        half = quantile * spread[1] * math.sqrt(2)
        difference = new - base
        low, high = difference - half, difference + half
        rows.append({"measure": label, "baseline": base, "candidate": new,
                     "difference": difference, "interval_95": [low, high],
                     "seed_spread": spread[1],
                     "verdict": "not shown" if low <= 0 <= high else
                                ("higher" if low > 0 else "lower")})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("candidate", type=Path, help="the candidate run's evaluate metrics.json")
    parser.add_argument("--baseline", type=Path, default=PROJECT / "results/evaluate/metrics.json")
    parser.add_argument("--study", type=Path, default=PROJECT / "results/ablation/default")
    parser.add_argument("--output", type=Path, default=PROJECT / "bench/results/compare_recipes.json")
    args = parser.parse_args()

    seed_runs = seeds_of(read_study(args.study), SPREAD_VARIANT)
    if len(seed_runs) - 1 not in T_QUANTILE_95:
        raise SystemExit(f"{args.study}: {len(seed_runs)} {SPREAD_VARIANT} seed runs; 2 to 11 needed")
    rows = compare(json.loads(args.baseline.read_text()), json.loads(args.candidate.read_text()),
                   seed_runs)
    for row in rows:
        low, high = row["interval_95"]
        print(f"{row['measure']:>24}: {row['baseline']:8.3f} -> {row['candidate']:8.3f}, "
              f"{row['difference']:+7.3f} [{low:+7.3f}, {high:+7.3f}] {row['verdict']}")
    report = {"baseline": str(args.baseline), "candidate": str(args.candidate),
              "study": str(args.study), "seeds": sorted(seed_runs), "rows": rows}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
