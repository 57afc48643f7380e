"""docs/RESULTS.md of the decisive study, in words made from its numbers.

Every sentence that compares two things is written by `comparison` from a findings.Comparison,
so its words ("lower", "higher", "not shown to differ") are the verdict of the interval over
pretraining seeds, never the mean's alone. Nothing here reads a file or draws: `write` in
study.decisive does, and hands the figures' paths in.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from study.decisive.answer import POOLED_CONTROL, answer_at
from study.decisive.findings import (
    BASELINE,
    CHOSEN_PAIRS,
    LABELS,
    PAPER_LAMBDA_PAIRS,
    SEMANTIC_MEASURES,
    SIDE_LABELS,
    VARIANTS,
    WEIGHTED_PAIRS,
    Comparison,
    against_best,
    best_on_curve,
    bin_rows,
    compare,
    expected_directions,
    label_at,
    lambda_curve,
    left_out,
    variant_at,
)
from study.decisive.plan import (
    FINETUNE_SEEDS,
    FIRST_ROUND,
    POWER_SEEDS,
    PRETRAIN_SEEDS,
    SEMANTIC_VARIANTS,
    THIRD_ROUND,
    THIRD_SEED,
    TUNING_PRETRAINED,
    TUNING_SEEDS,
    experiments,
)
from study.decisive.runs import DECISIVE_PRETRAIN_SEEDS, by_seed_pair, seed_pair_names
from study.layout import LAMBDA_GRID, PAPER_LAMBDA
from study.measures import MEASURES, group_key
from study.runs import machine_of, paired_records, records_of, run_class
from study.statistics import (
    NOT_SHOWN,
    SHOWN_HIGHER,
    SHOWN_LOWER,
    TOO_FEW_PAIRS,
    summarize,
    units_needed,
)
from study.tables import change_cell, fmt, interval_words, spread, table

# the measure the seeds-needed figure is worked out on (the paper's argument is about vehicles)
PLANNING_MEASURE = "D1 fg"
# the mask source of the control the answer holds the vehicles' masks against
CONTROL_SOURCE = POOLED_CONTROL.removeprefix("fgbg-")
# the measures of each variant's summary table, and their columns
SUMMARY_MEASURES = ("D1 all", "D1 fg", "D1 bg", "EPE all", "depth EPE 0-20 m",
                    "depth EPE 60-80 m", "depth EPE 50-80 m, fg", "disparity EPE > 80 m")
SUMMARY_COLUMNS = [f"{m} ({MEASURES[m].unit})" for m in SUMMARY_MEASURES]


@dataclass(frozen=True)
class Context:
    """What the report needs besides the runs: how it was made, the params, the figures."""

    command: str
    recipe: str
    params: dict | None         # the runs' params (None before any run)
    planned: int                # runs the plan holds (so far)
    lam: float | None           # the first round's chosen lambda (None until its tuning is done)
    fg_lam: float | None        # the second round's lambda of lowest D1 fg (None until known)
    figures: dict[str, str]     # figure name -> path relative to the report
    mask_stats: dict | None     # the mask sources' statistics (study.mask_statistics)
    estimate: object | None     # the second round's cost estimate (study.decisive.plan.Estimate)
    # the paper's network's training step over the study model's, and where it was measured
    paper_step_cost: tuple[float, str] | None = None
    stopped: str | None = None  # why the study stopped before its plan's end (None: it goes on)
    not_run: tuple[str, ...] = ()  # the planned runs not finished
    fg_retired: str | None = None  # why the fg-lambda part is retired (None: it is not)


# --- words from numbers ------------------------------------------------------------------------

def left_out_words(crossed: list[str]) -> str:
    """' Left out, its runs in two compute classes or in another than the comparison's: a
    (class) with b (class).'"""
    if not crossed:
        return ""
    return (f" Left out, {'its' if len(crossed) == 1 else 'their'} runs in two compute classes "
            f"or in another than the comparison's: {'; '.join(crossed)}.")


def pairs_left_out(left_out) -> str:
    """'; 2 pairs left out (other compute classes)' ('' for none), after a table's figure."""
    n = len(left_out)
    return f"; {n} pair{'s' if n != 1 else ''} left out (other compute classes)" if n else ""


def comparison(subject: str, other: str, c: Comparison | None,
               crossed: list[str] | None = None) -> str:
    """'<subject> against <other>: <measure> <diff> [interval] (3 pretraining seeds; per seed
    ...; 9 pairs: [interval]): <verdict>.' and the pairs left out (`crossed`), named."""
    crossing = left_out_words(list(c.left_out) if c is not None else crossed or [])
    if c is None:
        return (f"{subject} against {other}: "
                + ("no comparable pairs." if crossed else "no paired runs yet.") + crossing)
    unit = MEASURES[c.measure].difference_unit
    d = c.by_seed
    per_seed = ", ".join(f"{value:+.2f}" for _, value in sorted(d.by_pretraining.items()))
    pairs = c.by_pair.interval
    beside = "" if pairs is None else \
        f"; {c.by_pair.counted()}: [{pairs[0]:+.2f}, {pairs[1]:+.2f}]"
    words = {SHOWN_LOWER: f"lower with {subject}", SHOWN_HIGHER: f"higher with {subject}",
             NOT_SHOWN: "not shown to differ"}.get(d.verdict, d.verdict)
    rel = "" if d.relative is None or MEASURES[c.measure].signed else f", {d.relative:+.1f} %"
    return (f"{subject} against {other}: {c.measure} "
            f"{interval_words(d, count=False, unit=unit)}{rel} ({d.counted()}, per pretraining "
            f"seed {per_seed}{beside}): **{words}**.{crossing}")


def image(alt: str, path: str) -> str:
    """A figure's Markdown, or a note where the report drew none (no runs to draw yet)."""
    return f"![{alt}]({path})" if path else f"*({alt}: no figure yet, its runs have not finished)*"


# --- sections ----------------------------------------------------------------------------------

def variants_at(context: Context, lambdas) -> list[tuple[str, str]]:
    """(run-name variant, label) of every variant at each of `lambdas` it ran at: L_disp and
    L_disp + L_depth at the first round's lambda only, the fg/bg variants at each."""
    found = []
    for variant in VARIANTS:
        for lam in dict.fromkeys(lambdas):
            unsplit = variant in ("disp", "disp-depth")
            if lam is None or (unsplit and lam != context.lam):
                continue
            found.append((variant_at(variant, lam, context.lam),
                          label_at(variant, None if unsplit else lam)))
    return found


def not_run_words(context: Context) -> str:
    """'L_disp + fg/bg (oracle masks), lambda 0.8: 9 runs; ...': the planned runs not made, by
    variant and lambda."""
    missing = set(context.not_run)
    groups = []
    for name, label in variants_at(context, (context.lam, PAPER_LAMBDA, context.fg_lam)):
        runs = {run for sparse in (False, True)
                for run in seed_pair_names(name, sparse).values()} & missing
        missing -= runs
        if runs:
            groups.append(f"{label}: {len(runs)} run{'s' if len(runs) > 1 else ''}")
    if missing:
        groups.append(f"others: {', '.join(sorted(missing))}")
    return "; ".join(groups)


def section_title(context: Context, study: dict) -> str:
    done = len(records_of(study))
    if context.stopped:
        state = (f"stopped before the end of its plan: {context.stopped}. {done} of the "
                 f"{context.planned} runs planned have finished; not run: "
                 f"{not_run_words(context) or 'none'}. Every number below is of the finished "
                 "runs only")
    else:
        state = ("is complete" if done >= context.planned and context.fg_lam is not None
                 else f"is in progress: {done} of the {context.planned} runs planned so far "
                      "have finished; every number below is of the finished runs only")
    return (f"# Results: does semantic guidance help, or is it reweighting?\n\n"
            f"Generated by `{context.command}` from the metrics files in "
            f"`results/ablation/{context.recipe}/` (do not edit by hand). The study "
            f"{state}.")


def section_answer(study: dict, context: Context) -> str:
    """The study's answer, one paragraph a lambda (study.decisive.answer)."""
    fg_lam = None if context.fg_retired else context.fg_lam
    lambdas = [lam for lam in (PAPER_LAMBDA, fg_lam, context.lam) if lam is not None]
    found = [answer_at(study, lam, context.lam, stopped=context.stopped is not None)
             for lam in dict.fromkeys(lambdas)]
    sources = (context.mask_stats or {}).get("sources", {})
    how_far = "\"What each mask source marks\" gives how closely"
    if "depth_tv_distance_beyond_near" in sources.get(CONTROL_SOURCE, {}):
        pooled, detector = sources[CONTROL_SOURCE], sources["detector"]
        how_far = ("from 5 m on, its depth histogram is "
                   f"{fmt(pooled['depth_tv_distance_beyond_near'])} from the detector's, with "
                   f"{fmt(pooled['far_band_per_detector_pixel'])}x and "
                   f"{fmt(pooled['beyond_80_per_detector_pixel'])}x the detector's pixels at "
                   "50-80 m and beyond 80 m; nearer than 5 m, where "
                   f"{detector['depth_near_share']:.1f} % of the detector's pixels lie, the set "
                   "has no background and it marks none, so against it the detector's masks differ "
                   "in their semantics and in those nearest pixels (\"What each mask source "
                   "marks\")")
    control = ("Two controls without semantics, each of random pixels outside every vehicle at "
               "the depths of the detector's mask. The per-image control (second round) matches "
               "each image alone and moves a depth's shortfall to the image's nearest depths: "
               "it matches only approximately. The pooled control (third round, lambda 0.6 "
               "only) matches over the training set in every depth band where background "
               f"exists: {how_far}. Each comparison is on every measure of the "
               "sources' tables below; a direction only where its interval over pretraining "
               "seeds excludes zero, from 3 or more pretraining seeds of pairs in one compute "
               "class.")
    return "\n\n".join(["## What the controls point to", control, *found, (
        "The first round's control, depth-matched pixels of any kind, is not a control without "
        "semantics: most of its pixels are the vehicles themselves (\"What each mask source "
        "marks\"); it is kept under that name for the runs made with it.")])


def section_design(context: Context) -> str:
    params = context.params
    if params is None:
        return "## Design\n\nNo run has finished yet."
    model, pretrain, finetune = params["model"], params["pretrain"], params["finetune"]
    grid = ", ".join(f"{lam:g}" for lam in LAMBDA_GRID)
    chosen = "not chosen yet" if context.lam is None else f"**{context.lam:g}**"
    fg = "not known yet (its tuning runs are not all done)" if context.fg_lam is None else \
        f"**{context.fg_lam:g}**"
    return "\n".join([
        "## Design", "",
        (f"Every variant is pretrained with its own loss and masks ({pretrain['epochs']} epochs "
         f"of the pretraining pairs, lr {pretrain['lr']:g}, drops after "
         f"{pretrain['milestones']}) and finetuned with them ({finetune['epochs']} epochs, drops "
         f"after {finetune['milestones']}), as the paper does, from up to "
         f"{len(DECISIVE_PRETRAIN_SEEDS)} pretraining seeds x {len(FINETUNE_SEEDS)} finetuning "
         f"seeds. Model: PSMNet of width {model['width']}, {model['num_hourglasses']} "
         f"hourglass(es), maxdisp {model['maxdisp']}" + (
             "" if context.paper_step_cost is None else
             f" (the paper's network costs {context.paper_step_cost[0]:.1f}x its training step "
             f"at these crops on {context.paper_step_cost[1]}: "
             f"results/ablation/{context.recipe}/paper_step_cost.json, "
             "docs/WHAT-WE-TRIED.md)") + "."), "",
        (f"**First round** (pretraining seeds {', '.join(map(str, PRETRAIN_SEEDS))}). Lambda was "
         "chosen on a tuning split (the 160 training pairs split 128 / 32, "
         f"`data/splits/kitti2015_tune_train.txt`, `kitti2015_tune.txt`): each lambda of {grid} "
         f"finetuned from one {LABELS[TUNING_PRETRAINED]} pretraining with "
         f"{len(FINETUNE_SEEDS)} seeds, the lowest mean D1 all winning: {chosen}. At lambda 0 "
         "vehicles get no depth loss at all (L = L_disp + beta L_depth_bg). The variants L_disp, "
         "L_disp + L_depth and the fg/bg loss with the detector's, the oracle's (obj_map) and "
         "depth-matched masks of any kind ran at that lambda."), "",
        (f"**Second round.** The fg/bg loss with the detector's, the oracle's and "
         "*background-matched* masks (random pixels outside every vehicle, dilated by 3 px, as "
         "many per 0.25 px bin of true disparity as the detector's mask marks, the nearest bins "
         "filling a short one: a reweighting by depth without semantics, matched "
         "approximately: \"What each mask source marks\") at lambda "
         f"{PAPER_LAMBDA:g} (the paper's) and at the first round's "
         f"lambda, from three pretraining seeds; a third pretraining seed ({THIRD_SEED}) for the "
         "first round's variants; the tuning split again from pretraining seed "
         f"{THIRD_SEED}, so that lambda's curves rest on {len(TUNING_SEEDS)} pretraining seeds. "
         "The criterion for the second round's other lambda is the lowest mean D1 fg (the "
         f"paper's argument is about vehicles), not an identified optimum (\"Lambda on the "
         f"tuning split\"); its lambda: {fg}. The validation images are used for nothing but "
         "the report."), "",
        (f"**Third round** (part power). At lambda {PAPER_LAMBDA:g}, the detector's, the "
         "oracle's and the pooled background-matched fg/bg loss (as many background pixels "
         "per depth band over the whole training set as the detector's masks mark, a band's "
         "shortfall in one image drawn from the others' background in that band; none where "
         "the set has no background) and L_disp + L_depth, each pretrained "
         f"with its own loss from {len(POWER_SEEDS)} more pretraining seeds "
         f"({POWER_SEEDS[0]}-{POWER_SEEDS[-1]}), finetuned once each, in the portable mode "
         "(runtime.portable: one compute class on every CPU kind): the number of seeds from "
         "the per-seed spread of the second round's pairs (\"Seeds needed\")."), "",
        ("**Statistics** (study.statistics). Runs are paired by (pretraining seed, finetuning "
         "seed): the same initial weights and crops, only the loss and masks differ. The "
         "finetunings of one pretraining share it, so the unit is the pretraining seed: each "
         "seed's mean difference over its finetunings is one sample, and the 95 % interval is "
         "Student's t over them (2 degrees of freedom for three seeds). A direction counts as "
         "shown (**lower** / **higher**, * in the tables) only when that interval excludes "
         "zero, otherwise *not shown*, whatever the mean says. A comparison keeps the pairs of "
         "one compute class (the class with the most pretraining seeds; pairs across classes, "
         "or in another class, are left out and named); with fewer than 3 pretraining seeds "
         "there is no direction (*too few comparable pairs*). An expected size holds only where "
         "the interval's bound nearest zero reaches it. The interval over the pairs taken as "
         "independent (9 pairs for three seeds) is narrower and stands beside it, labelled; the "
         "verdicts never rest on it."), "",
        ("Ground truth: dense (every pixel with depth) unless a section says sparse "
         "(`synth.finetune.sparse`: LiDAR-like scan lines, 30 % of the rows, for finetuning and "
         "evaluation). Foreground: the dataset's vehicles."),
    ])


def section_mask_stats(context: Context) -> str:
    stats = context.mask_stats
    if not stats:
        return ""
    rows = [[source, fmt(s["share_mean"]), fmt(s["share_sd"]), fmt(s["depth_median"], 1),
             fmt(s["depth_far_share"], 1), fmt(s["on_vehicles_share"], 1),
             fmt(s["iou_with_vehicles"]), fmt(s["marked_per_detector_pixel"])]
            for source, s in stats["sources"].items()]
    lines = [
        "## What each mask source marks", "",
        (f"Over the {stats['images']} finetuning training pairs, with the masks the second "
         "round trains with (`python scripts/report.py mask-stats`, from data/synth/kitti and "
         f"data/masks/finetune.h5; machine: {stats.get('machine', 'not recorded')}). Chance: "
         f"vehicles are {stats['chance_on_vehicles_share']:.1f} % of the pixels with ground "
         "truth. A control without semantics must sit at or below it; the detector's masks "
         "near 100 %."), "",
        table(["masks", "pixel share (%), mean", "sd over images",
               "median true depth of the marked pixels (m)", "marked pixels beyond 50 m (%)",
               "marked pixels on true vehicles (%)", "IoU with the vehicles, mean",
               "marked pixels per detector pixel"], rows)]
    pretraining = stats.get("pretraining")
    sets = [(f"the {stats['images']} finetuning training pairs", stats["sources"])]
    if pretraining:
        sets.append((f"the {pretraining['images']} pretraining pairs", pretraining["sources"]))
    for where, sources in sets:
        if not all("depth_tv_distance_beyond_near" in s for s in sources.values()):
            continue
        matched = [[source, fmt(s.get("depth_tv_distance")),
                    fmt(s.get("depth_tv_distance_beyond_near")), fmt(s.get("depth_near_share"), 1),
                    fmt(s.get("far_band_per_detector_pixel")),
                    fmt(s.get("beyond_80_per_detector_pixel"))] for source, s in sources.items()]
        lines += ["", (f"Over {where}: how closely each source's marked pixels match the "
                       "detector mask's depths (a control matched by depth should sit near 0, "
                       "near the detector's near share, and near 1): the total variation "
                       "distance of the 10 m depth histograms (0: the same shares, 1: disjoint), "
                       "over all depths and from 5 m on (nearer, the road is not in view and "
                       "there is no background), and the marked pixels at 50-80 m and beyond "
                       "80 m per detector pixel there."), "",
                  table(["masks", "depth histogram's distance from the detector's",
                         "the same from 5 m on", "marked pixels nearer than 5 m (%)",
                         "pixels at 50-80 m per detector pixel",
                         "pixels beyond 80 m per detector pixel"], matched)]
    return "\n".join(lines)


def no_runs(context: Context, what: str) -> str:
    """'No paired runs yet.', or, where the study has stopped, that there will be none."""
    return (f"{what}: the study stopped before they were made." if context.stopped
            else f"{what} yet.")


def section_sources(study: dict, context: Context, lam: float | None, pairs, title: str) -> str:
    if lam is None:
        return ""
    compared = []  # (the sides' labels, {measure: Comparison or None}, the pairs left out)
    for subject, other in pairs:
        names = variant_at(subject, lam, context.lam), variant_at(other, lam, context.lam)
        compared.append(((SIDE_LABELS[subject], SIDE_LABELS[other]),
                         {label: compare(study, *names, label) for label in SEMANTIC_MEASURES},
                         left_out(study, *names)))
    if not any(crossed or any(found.values()) for _, found, crossed in compared):
        return f"## {title}\n\n{no_runs(context, 'No paired runs')}"
    rows = []
    for sides, found, _ in compared:
        rows.append([f"{sides[0]} - {sides[1]}",
                     *(change_cell(c.by_seed if c else None) for c in found.values())])
    lines = [f"## {title}", "",
             ("Change (%, [95 % interval over pretraining seeds], * shown), dense ground truth, "
              f"lambda {lam:g}:"), "",
             table(["comparison", *SEMANTIC_MEASURES], rows), ""]
    for sides, found, crossed in compared:
        if all(c is None for c in found.values()):
            lines.append("- " + (comparison(*sides, None, crossed) if crossed else
                                 f"{sides[0]} against {sides[1]}: "
                                 + no_runs(context, "no paired runs")))
        else:  # every measure of the table, not a selection
            lines += ["- " + comparison(*sides, found[label], crossed)
                      for label in SEMANTIC_MEASURES]
    needed = seeds_needed_words(compared)
    return "\n".join(lines + ([""] + needed if needed else []))


def section_fg_lambda(study: dict, context: Context) -> str:
    """The mask sources at the lambda of lowest mean D1 fg, where it is neither lambda 0.6 nor
    the first round's, or why that part is retired."""
    fg_lam = context.fg_lam
    if context.fg_retired:
        return (f"## The mask sources at the lambda of lowest mean D1 fg ({fg_lam:g}): "
                f"retired\n\nThis part is retired: {context.fg_retired}.")
    if fg_lam in (None, context.lam, PAPER_LAMBDA):
        return ""
    return section_sources(study, context, fg_lam, WEIGHTED_PAIRS,
                           f"The mask sources at the lambda of lowest D1 fg ({fg_lam:g})")


def seeds_needed_words(compared) -> list[str]:
    """How many pretraining seeds each comparison's D1 fg would need for its interval to
    exclude zero at its mean, from the per-seed spread of its finished pairs (a planning
    figure, no verdict)."""
    words = []
    for sides, found, _ in compared:
        c = found[PLANNING_MEASURE]
        if c is None or c.by_seed.n < 2:
            continue
        n = units_needed(c.by_seed.samples)
        words.append(f"{sides[0]} - {sides[1]}: "
                     + (f"{n} pretraining seeds" if n else "more than 30 pretraining seeds"))
    if not words:
        return []
    return [(f"Seeds needed, from the per-seed spread of the finished pairs: the pretraining "
             f"seeds at which {PLANNING_MEASURE}'s interval would exclude zero if more seeds kept "
             f"its mean and spread (a planning figure, not a verdict): {'; '.join(words)}.")]


def section_verdicts(study: dict, context: Context) -> str:
    tables = []
    for sparse in (False, True):
        checks = expected_directions(study, context.lam, sparse)
        if checks:
            rows = [[v.expectation, v.measured + pairs_left_out(v.left_out), v.verdict,
                     "" if v.by_pair_verdict == v.verdict else
                     f"{v.by_pair_verdict} ({v.by_pair.counted()})"] for v in checks]
            tables += [f"**{'Sparse' if sparse else 'Dense'} ground truth**",
                       table(["expected", "measured [95 % interval]", "verdict",
                              "by the pairs' interval"], rows)]
    return "\n\n".join([
        "## The first round's expected directions",
        ("What the first round expected if the paper holds here, on the finished runs "
         "(all pretraining seeds). The verdict rests on the pretraining seeds; the pairs' "
         "verdict is given where it says otherwise (the first round's report used it)."),
        *(tables or ["No variant and its baseline have finished yet."])])


def section_against_disp(study: dict, context: Context) -> str:
    variants = [(v, context.lam) for v in (*SEMANTIC_VARIANTS, "fgbg-depth-matched-any")]
    variants += [(v, PAPER_LAMBDA) for v in SEMANTIC_VARIANTS] + [("disp-depth", None)]
    rows, apart = [], []
    for variant, lam in variants:
        name = variant_at(variant, lam, context.lam)
        found = [compare(study, name, BASELINE, label) for label in SEMANTIC_MEASURES]
        cells = [change_cell(c.by_seed if c else None) for c in found]
        if any(cell != "-" for cell in cells):
            left = next((pairs_left_out(c.left_out) for c in found if c), "")
            rows.append([label_at(variant, lam) + left.replace(";", ","), *cells])
        elif left_out(study, name, BASELINE):
            apart.append(label_at(variant, lam))
    apart_words = ("Not in the table, as none of their pairs with L_disp lies in one compute "
                   f"class: {'; '.join(apart)}.") if apart else ""
    return "\n".join(["## Every variant against L_disp", "",
                      ("Change against L_disp (%, [95 % interval over pretraining seeds], * "
                       "shown), dense ground truth:"), "",
                      table(["variant", *SEMANTIC_MEASURES], rows) if rows else "No run yet.", "",
                      *([apart_words, ""] if apart else []),
                      image("controls", context.figures.get("controls", ""))])


def seeds_named(seeds: list[int]) -> str:
    """'seed 0', 'seeds 0, 2' ('' for none)."""
    if not seeds:
        return ""
    return f"seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"


def section_lambda(study: dict, context: Context) -> str:
    curves = {label: lambda_curve(study, label) for label in ("D1 all", "D1 fg", "D1 bg")}
    keys = [f"{lam:g}" for lam in LAMBDA_GRID] + ["disp", "disp-depth"]
    names = [f"lambda {k}" for k in keys[:-2]] + [LABELS["disp"], LABELS["disp-depth"]]

    def point(p):
        if p is None:
            return "-"
        seeds = "" if p.by_seed is None else f" [{p.by_seed[0]:.2f}, {p.by_seed[1]:.2f}]"
        runs = "" if p.by_run is None else f"; runs [{p.by_run[0]:.2f}, {p.by_run[1]:.2f}]"
        return f"{p.mean:.2f}{seeds}{runs} ({len(p.seeds)}, {p.runs})"

    rows = [[name] + [point(curves[label][key]) for label in curves]
            for name, key in zip(names, keys)]
    # the seeds named are those of finished runs: the page is written while the study runs
    finished = sorted({seed for point in curves["D1 all"].values() if point is not None
                       for seed in point.seeds})
    waiting = [seed for seed in TUNING_SEEDS if seed not in finished]
    planned = f" ({seeds_named(waiting)} planned, not run yet)" if waiting else ""
    lines = ["## Lambda on the tuning split", "",
             (f"Mean over the tuning runs (finetuned on 128 pairs, scored on the 32 tuning pairs) "
              f"from {LABELS[TUNING_PRETRAINED]} pretrainings of "
              f"{seeds_named(finished) or 'no seed yet'}{planned}"
              "; each pretraining seed's mean is the mean of its finetunings. The first interval "
              "is over the pretraining seeds (with two, Student's t has one degree of freedom: "
              "wide), the second over the runs, labelled; (pretraining seeds, runs)."), "",
             table(["finetuned with", *(f"{label} (%)" for label in curves)], rows), "",
             image("lambda curve", context.figures.get("lambda", "")), ""]
    for label in ("D1 fg", "D1 all"):
        best = best_on_curve(curves[label])
        if best is None:
            lines.append(f"- {label}: not every lambda has its runs yet.")
            continue
        others = against_best(study, label, best)
        counted = next(iter(others.values())).counted() if others else "-"
        verdicts = {d.verdict for d in others.values()}
        beaten = [f"{lam:g}" for lam, d in others.items() if d.verdict == SHOWN_HIGHER]
        if verdicts <= {TOO_FEW_PAIRS}:
            found = ("no lambda is shown higher or lower than it: too few comparable pairs "
                     f"({counted})")
        else:
            found = (f"shown higher than there at lambda {', '.join(beaten)} ({counted})" if beaten
                     else f"no other lambda is shown higher ({counted})")
        lines.append(f"- {label}: lowest mean at lambda {best:g}; {found}: the mean's lambda "
                     f"is {'identified' if len(beaten) == len(others) else 'not identified'}.")
    lines.append(f"- The second round's criterion is D1 fg, so its lambda (the lowest mean, not "
                 f"an identified one) is "
                 f"{'not known yet' if context.fg_lam is None else f'{context.fg_lam:g}'}.")
    return "\n".join(lines)


def summary_spreads(records) -> list[str]:
    """Mean +- sd of `records` on each of SUMMARY_MEASURES."""
    return [spread(MEASURES[m].of(r) for r in records) for m in SUMMARY_MEASURES]


def section_summary(study: dict, context: Context, sparse: bool = False) -> str:
    rows = []
    for name, label in variants_at(context, (context.lam, PAPER_LAMBDA, context.fg_lam)):
        runs = by_seed_pair(study, name, sparse)
        if runs:
            rows.append([label, str(len({p for p, _ in runs})), str(len(runs)),
                         *summary_spreads(runs.values())])
    what = "sparse" if sparse else "dense"
    return "\n".join([f"## Every variant, {what} ground truth", "",
                      f"Mean +- sd over the runs (validation images, {what} ground truth):", "",
                      table(["variant", "pretrainings", "runs", *SUMMARY_COLUMNS], rows)
                      if rows else "No run has finished yet."])


def section_bins(study: dict, variant: str, baseline: str = BASELINE, sparse: bool = False,
                 title: str | None = None) -> str:
    """Per-bin paired changes of depth and disparity error, all pixels and vehicles."""
    rows = bin_rows(study, variant, baseline, sparse)
    title = title or (f"### Per bin: {LABELS.get(variant, variant)} against "
                      f"{LABELS.get(baseline, baseline)}{', sparse' if sparse else ''}")
    if not rows:
        return f"{title}\n\nNo paired runs yet."
    _, base, _ = paired_records(study, seed_pair_names(variant, sparse),
                                seed_pair_names(baseline, sparse))

    def base_mean(figure, group, b):
        key = group_key(figure, group)
        summary = summarize(m[key][b] for m in base.values() if m[key][b] is not None)
        return "-" if summary is None else fmt(summary.mean)

    body = [[r.bin, f"{r.pixels:.0f}", f"{r.pixels_fg:.0f}",
             base_mean("depth_epe", "all", r.bin) if r.depth else "-", change_cell(r.depth),
             base_mean("epe_by_depth", "all", r.bin), change_cell(r.disparity),
             base_mean("depth_epe", "fg", r.bin) if r.depth_fg else "-", change_cell(r.depth_fg),
             base_mean("epe_by_depth", "fg", r.bin), change_cell(r.disparity_fg)]
            for r in rows]
    header = ["true depth (m)", "pixels", "pixels fg", "depth EPE (m)", "change",
              "disparity EPE (px)", "change", "fg depth EPE (m)", "change",
              "fg disparity EPE (px)", "change"]
    return "\n".join([title, "", ("The baseline's mean error per bin and the change (%, [95 % "
                      "interval over pretraining seeds], * shown); pixel counts per run of the "
                      "validation set. Beyond 80 m in disparity only: a depth error there is "
                      "mostly the 1 / d of a small disparity."), "", table(header, body)])


def section_pretrained(study: dict, context: Context) -> str:
    rows = []
    for name, label in variants_at(context, (context.lam, PAPER_LAMBDA)):
        # one pretrained model per pretraining seed, whichever finetuning recorded it
        models = {p: m for (p, _), m in
                  by_seed_pair(study, name, record="pretrained_evaluate.json").items()}
        if models:
            rows.append([label, str(len(models)), *summary_spreads(models.values())])
    return "\n".join(["### Before finetuning: each variant's pretrained models", "",
                      ("Mean +- sd over the pretraining seeds (validation images, dense ground "
                      "truth); too few models for an interval."), "",
                      table(["pretrained with", "models", *SUMMARY_COLUMNS], rows)
                      if rows else "No run has finished yet."])


def section_classes(study: dict) -> str:
    """How many runs each compute class holds, and the rule that pairs only within one."""
    classes = Counter(run_class(entry) or "not recorded" for entry in study.values()
                      if "run" in entry)
    rows = [[label, str(count)] for label, count in sorted(classes.items())]
    return "\n".join([
        "## Compute classes", "",
        ("A pair is compared only when both its runs lie in one compute class "
         "(study.runs.comparable): one CPU class (model name and widest vector extension) in one "
         "precision, or both in the portable mode (fp32, the kernels pinned to AVX2). Runs of "
         "different classes train like different seeds, so a pair across classes would mix the "
         "machine into the loss's effect. Pairs left out are named with their comparison; the "
         "intervals and verdicts rest on the rest."), "",
        table(["compute class", "runs"], rows) if rows else "No run has finished yet."])


def section_cost(study: dict, context: Context) -> str:
    """Per round and per machine (a round may span CPUs): what its runs trained, and how long."""
    lines = ["## Cost", ""]
    finished = {name for name in study if "run" in study[name]}
    first = {name for name, _ in experiments(FIRST_ROUND, context.lam)} & finished
    third = {name for name, _ in experiments(THIRD_ROUND, context.lam)} & finished
    undated = False  # a record from before machine_description named the CPU's generation
    rounds = {"first": first, "second": finished - first - third, "third": third}
    for round_name, names in rounds.items():
        by_machine: dict[str, list[dict]] = {}
        for name in sorted(names):
            record = study[name]["run"]
            label = machine_of(record) or "an unrecorded machine"
            undated |= "machine" in record and "cpu_generation" not in record["machine"]
            by_machine.setdefault(label, []).append(study[name])
        for label, entries in by_machine.items():
            # runs made since wall times left the metrics (they must repeat bit for bit) have
            # none per phase: their cost is in run.json's wall time only
            pretrainings = {(e["pretrain.json"]["seconds"], e["pretrain.json"]["steps"])
                            for e in entries if e.get("pretrain.json", {}).get("steps")
                            and "seconds" in e["pretrain.json"]}
            finetunes = [e["finetune.json"]["seconds"] for e in entries
                         if "seconds" in e.get("finetune.json", {})]
            walls = [e["run"]["seconds"] for e in entries if e["run"].get("seconds") is not None]
            # a run already running when the runner's call began has no wall time
            untimed = (f" ({len(entries) - len(walls)} of them not timed, and not in that)"
                       if walls and len(walls) < len(entries) else "")
            took = (f"took {sum(walls) / 3600:.1f} h of wall time, a mean "
                    f"{sum(walls) / len(walls) / 60:.0f} min a run (run.json: evaluation and DVC "
                    "included)") if walls else "were not timed (run.json)"
            training = (sum(s for s, _ in pretrainings) + sum(finetunes)) / 3600
            step = summarize(s / n for s, n in pretrainings)
            finetune = summarize(s / 60 for s in finetunes)
            phases = (
                f"{len(pretrainings)} pretraining(s) and {len(finetunes)} finetuning(s) trained "
                f"for {training:.1f} h (their metrics' seconds, each pretraining once), a mean "
                f"{fmt(step and step.mean, 3)} s per pretraining step and "
                f"{fmt(finetune and finetune.mean, 1)} min per finetuning; "
            ) if pretrainings or finetunes else ("no phase times (the metrics hold none, so "
                                                 "that they repeat bit for bit); ")
            lines.append(f"- The {round_name} round, on {label}: {phases}its {len(entries)} "
                         f"exported runs{untimed} {took}.")
    if undated:
        lines += ["", ("Runs recorded before machine records held the CPU's generation (family "
                       "and model) name the CPU by its model name only: one such label may cover "
                       "CPUs of different generations and speeds.")]
    if context.estimate is not None:
        lines += ["", (f"The second round's estimate before running (`python scripts/studies.py "
                       f"estimate --recipe {context.recipe} --parts weighted seed2 fg-lambda`): "
                       f"{context.estimate}.")]
    return "\n".join(lines)


def render(context: Context, study: dict) -> str:
    lam = context.lam
    parts = [
        section_title(context, study),
        section_answer(study, context),
        section_design(context),
        section_mask_stats(context),
        section_sources(study, context, PAPER_LAMBDA, PAPER_LAMBDA_PAIRS,
                        f"The mask sources at the paper's lambda, {PAPER_LAMBDA:g}"),
        section_fg_lambda(study, context),
        section_sources(study, context, lam, CHOSEN_PAIRS,
                        f"The mask sources at the first round's lambda ({lam:g})"
                        if lam is not None else ""),
        section_lambda(study, context),
        section_verdicts(study, context),
        section_against_disp(study, context),
        section_summary(study, context),
        section_pretrained(study, context),
        "## Error per depth bin\n\n" + image("per-bin change", context.figures.get("bins", "")),
        section_bins(study, variant_at("fgbg", PAPER_LAMBDA, lam),
                     variant_at("fgbg-background-matched", PAPER_LAMBDA, lam),
                     title=f"### Per bin: detector masks against background-matched pixels, "
                           f"lambda {PAPER_LAMBDA:g}"),
        section_bins(study, "disp-depth"),
        section_bins(study, "fgbg"),
        section_summary(study, context, sparse=True),
        section_bins(study, "disp-depth", sparse=True),
        section_bins(study, "fgbg", sparse=True),
        ("## Error maps\n\nThe first validation image, pretraining seed 0, finetuning seed 0, "
         "each variant (error of the final model):\n\n"
         + image("error maps", context.figures.get("error_maps", ""))),
        section_classes(study),
        section_cost(study, context),
    ]
    return "\n\n".join(part for part in parts if part) + "\n"

