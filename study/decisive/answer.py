"""The decisive study's answer at one lambda, in words made from its verdicts.

The detector's masks and the oracle's (exactly the vehicles) are each held against the
background-matched control (random background pixels at the detector mask's depths) on D1 fg,
the vehicles' 50-80 m depth error and D1 all. The vehicles' semantics is claimed only where the
oracle's masks show a gain too; a gain of the detector's masks alone says which pixels they mark
matters, not that their being vehicles does.
"""

from __future__ import annotations

from study.decisive.findings import compare, left_out, variant_at
from study.decisive.runs import DECISIVE_PRETRAIN_SEEDS
from study.statistics import SHOWN_HIGHER, SHOWN_LOWER

ANSWER_MEASURES = ("D1 fg", "depth EPE 50-80 m, fg", "D1 all")
CONTROL = "fgbg-background-matched"


def _against_control(study: dict, variant: str, lam: float, chosen: float | None) -> dict | None:
    """{measure label: Comparison} of `variant` minus the background-matched control at `lam`,
    None until every one of them has paired runs."""
    found = {label: compare(study, variant_at(variant, lam, chosen),
                            variant_at(CONTROL, lam, chosen), label)
             for label in ANSWER_MEASURES}
    return None if any(c is None for c in found.values()) else found


def _shown(found: dict, verdict: str) -> list[str]:
    return [label for label, c in found.items() if c.verdict == verdict]


ANSWER_WORDS = {"depth EPE 50-80 m, fg": "the vehicles' 50-80 m depth error"}


def _listed(labels) -> str:
    """'D1 fg, the vehicles' 50-80 m depth error and D1 all'."""
    words = [ANSWER_WORDS.get(label, label) for label in labels]
    return words[0] if len(words) == 1 else f"{', '.join(words[:-1])} and {words[-1]}"


def answer_at(study: dict, lam: float, chosen: float | None, stopped: bool = False) -> str:
    """The answer at `lam` (`chosen`: the first round's lambda, whose runs carry no lambda in
    their names): the detector's masks, then the oracle's, against the control. `stopped`: the
    study will make no more runs, so what is missing stays missing."""
    detector = _against_control(study, "fgbg", lam, chosen)
    crossed = left_out(study, variant_at("fgbg", lam, chosen), variant_at(CONTROL, lam, chosen))
    if detector is None and crossed:
        return (f"At lambda {lam:g} the detector's masks and the background-matched control "
                f"have no pairs in one compute class ({len(crossed)} left out, named below): "
                "no answer there.")
    if detector is None:
        return (f"At lambda {lam:g} the detector's masks and the background-matched control "
                "were not both run before the study stopped: no answer there." if stopped else
                f"At lambda {lam:g} the background-matched control has not finished: no "
                "answer there yet.")
    first = detector[ANSWER_MEASURES[0]].by_seed
    n = first.counted()
    if first.interval is None:
        return (f"At lambda {lam:g}, {n} finished before the study stopped: too few for an "
                "interval, no answer there." if stopped else
                f"At lambda {lam:g}, {n} has finished: too few for an interval, no answer "
                "there yet.")
    every = _listed(ANSWER_MEASURES)
    better, worse = _shown(detector, SHOWN_LOWER), _shown(detector, SHOWN_HIGHER)
    if better:
        rest = [label for label in ANSWER_MEASURES if label not in better]
        words = (f"At lambda {lam:g} the detector's masks train better than background pixels "
                 f"at the same depths on {_listed(better)} ({n})"
                 + (f"; on {_listed(rest)} that is not shown." if rest else "."))
    else:
        words = (f"At lambda {lam:g} the detector's masks are not shown to train better than "
                 f"background pixels at the same depths on any of {every} ({n}).")
    if worse:
        words += f" The control does better than the detector's masks on {_listed(worse)}."
    oracle = _against_control(study, "fgbg-oracle", lam, chosen)
    oracle_better = []
    if oracle is None and left_out(study, variant_at("fgbg-oracle", lam, chosen),
                                   variant_at(CONTROL, lam, chosen)):
        words += (" The oracle's runs and the control's have no pairs in one compute class: "
                  "no answer for the oracle's masks.")
    elif oracle is None:
        words += " The oracle's runs against the control have not all finished."
    else:
        oracle_better, oracle_worse = _shown(oracle, SHOWN_LOWER), _shown(oracle, SHOWN_HIGHER)
        words += (f" The oracle's masks (exactly the vehicles) train better than the control on "
                  f"{_listed(oracle_better)}." if oracle_better else
                  " The oracle's masks (exactly the vehicles) are not shown to train better than "
                  "the control on any of them.")
        if oracle_worse:
            words += f" The control does better than the oracle's on {_listed(oracle_worse)}."
    if better and oracle_better:
        words += (" So there the split's effect depends on which pixels are vehicles, not only "
                  "on how many are weighted at which depths.")
    elif better:
        words += (" So there the split's effect depends on which pixels the detector's masks "
                  "mark, not only on how many are weighted at which depths"
                  + ("." if oracle is None else "; that it is their being vehicles is not "
                     "shown, as the oracle's masks do not show it."))
    elif oracle_better:
        words += (" So there the split's effect depends on which pixels are vehicles, not only "
                  "on how many are weighted at which depths; the detector's masks do not show "
                  "it.")
    else:
        words += (" What the split does here is not shown to be more than a reweighting of "
                  "pixels by depth.")
    if first.n < len(DECISIVE_PRETRAIN_SEEDS):
        words += (f" Of the {len(DECISIVE_PRETRAIN_SEEDS)} pretraining seeds planned, {first.n} "
                  + ("finished before the study stopped." if stopped else
                     f"{'has' if first.n == 1 else 'have'} finished: this may change with the "
                     "rest."))
    return words
