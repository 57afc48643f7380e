"""The decisive study's answer at one lambda, in words made from its verdicts only.

Each comparison of findings.PAPER_LAMBDA_PAIRS (WEIGHTED_PAIRS away from lambda 0.6) on every
measure of the sources' tables: where it is shown lower, where higher, and that the rest is not
shown; too few pretraining seeds of comparable pairs give no direction. No sentence reads a
cause into them: where the oracle does not show what the detector shows, the page says that it
does not replicate it.
"""

from __future__ import annotations

from study.decisive.findings import (
    PAPER_LAMBDA_PAIRS,
    SEMANTIC_MEASURES,
    WEIGHTED_PAIRS,
    compare,
    left_out,
    variant_at,
)
from study.decisive.plan import planned_pretrain_seeds
from study.decisive.runs import by_seed_pair
from study.layout import PAPER_LAMBDA
from study.statistics import SHOWN_HIGHER, SHOWN_LOWER, TOO_FEW_PAIRS

# the controls: background pixels at the detector mask's depths, matched image by image (the
# second round's, approximately) and over the set in every depth band (the third round's, at
# the paper's lambda only)
PER_IMAGE_CONTROL = "fgbg-background-matched"
POOLED_CONTROL = "fgbg-background-matched-pooled"
# the words for each comparison the answer makes, (variant, baseline) -> words
COMPARISON_WORDS = {
    ("fgbg", PER_IMAGE_CONTROL): "the detector's masks against the per-image control",
    ("fgbg-oracle", PER_IMAGE_CONTROL): "the oracle's masks against the per-image control",
    ("fgbg", POOLED_CONTROL): "the detector's masks against the pooled control",
    ("fgbg-oracle", POOLED_CONTROL): "the oracle's masks against the pooled control",
    ("fgbg-oracle", "fgbg"): "the oracle's masks against the detector's",
    ("fgbg", "disp-depth"): "the detector's fg/bg loss against L_disp + L_depth"}


def listed(labels) -> str:
    """'D1 fg, D1 all and the vehicles' depth EPE 50-80 m' (a measure of the vehicles' pixels,
    "..., fg" in the tables, named so that the list's commas stay the list's)."""
    words = [f"the vehicles' {label.removesuffix(', fg')}" if label.endswith(", fg") else label
             for label in labels]
    return words[0] if len(words) == 1 else f"{', '.join(words[:-1])} and {words[-1]}"


def comparison_words(study: dict, variant: str, baseline: str, lam: float,
                     chosen: float | None, stopped: bool) -> tuple[str, dict]:
    """One sentence on a comparison, and its {verdict: measures} ({} where it has none)."""
    words = COMPARISON_WORDS[(variant, baseline)]
    names = variant_at(variant, lam, chosen), variant_at(baseline, lam, chosen)
    found = {label: compare(study, *names, label) for label in SEMANTIC_MEASURES}
    if any(c is None for c in found.values()):
        crossed = left_out(study, *names)
        missing = (f"no pairs in one compute class ({len(crossed)} left out, named below)"
                   if crossed else "not both run before the study stopped" if stopped
                   else "not both finished yet")
        return f"{words}: {missing}", {}
    by_verdict: dict[str, list[str]] = {}
    for label, c in found.items():
        by_verdict.setdefault(c.verdict, []).append(label)
    counted = found[SEMANTIC_MEASURES[0]].by_seed.counted()
    if TOO_FEW_PAIRS in by_verdict:
        return f"{words}: too few comparable pairs for a direction ({counted})", {}
    parts = [f"{direction} on {listed(by_verdict[verdict])}"
             for verdict, direction in ((SHOWN_LOWER, "lower"), (SHOWN_HIGHER, "higher"))
             if verdict in by_verdict]
    rest = [label for label, c in found.items() if c.verdict not in (SHOWN_LOWER, SHOWN_HIGHER)]
    if rest:
        parts.append("not shown on any measure" if len(rest) == len(SEMANTIC_MEASURES)
                     else f"not shown on {listed(rest)}")
    return f"{words} ({counted}): {'; '.join(parts)}", by_verdict


def answer_at(study: dict, lam: float, chosen: float | None, stopped: bool = False) -> str:
    """The answer at `lam` (`chosen`: the first round's lambda, whose runs carry no lambda in
    their names) as a Markdown list. `stopped`: the study will make no more runs, so what is
    missing stays missing."""
    lines, verdicts = [], {}
    for variant, baseline in PAPER_LAMBDA_PAIRS if lam == PAPER_LAMBDA else WEIGHTED_PAIRS:
        line, by_verdict = comparison_words(study, variant, baseline, lam, chosen, stopped)
        lines.append(line)
        verdicts[(variant, baseline)] = by_verdict
    planned = planned_pretrain_seeds(lam)
    seeds = {seed for seed, _ in by_seed_pair(study, variant_at("fgbg", lam, chosen))}
    finished = "" if not 0 < len(seeds) < len(planned) else (
        f"of the {len(planned)} pretraining seeds planned, {len(seeds)} "
        + ("finished before the study stopped" if stopped else
           "have finished: this may change with the rest"))
    reasons = {line.split(": ", 1)[1] for line in lines}
    if len(reasons) == 1 and not any(verdicts.values()):  # one reason for every comparison
        return (f"At lambda {lam:g}: {reasons.pop()}, for each of the comparisons"
                + (f"; {finished}." if finished else "."))
    for control, name in ((PER_IMAGE_CONTROL, "per-image"), (POOLED_CONTROL, "pooled")):
        detector = verdicts.get(("fgbg", control), {})
        oracle = verdicts.get(("fgbg-oracle", control), {})
        gained = detector.get(SHOWN_LOWER, [])
        if gained and oracle:
            unreplicated = [label for label in gained if label not in oracle.get(SHOWN_LOWER, [])]
            lines.append(f"the oracle's masks do not replicate the detector's gain over the "
                         f"{name} control on {listed(unreplicated)}" if unreplicated else
                         f"both sources that mark vehicles are shown lower than the {name} "
                         f"control on {listed(gained)}")
    if finished:
        lines.append(finished)
    return "\n".join([f"At lambda {lam:g}:", "", *(f"- {line}." for line in lines)])
