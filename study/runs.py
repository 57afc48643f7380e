"""A study's finished runs, read from results/ablation/<profile>/, and how reports find them.

A study is a dict run name -> entry, as `read_study` returns it; an entry holds "metrics" (the
run's evaluate.json), "run" (its run.json: params, seconds, machine, commit) where there is one,
the phases' records (pretrain.json, finetune.json, pretrained_evaluate.json) and the per-epoch
L_disp of its training as (epoch, value) rows. Runs are found by the names the plans give them
(study.layout; a study's own keys in its folder), keyed by their seeds for
study.statistics.
"""

from __future__ import annotations

import csv
import json
import statistics
from pathlib import Path

from pipeline.machine import compute_class, machine_label
from study.layout import seed_of
from study.statistics import pretraining_seed

# the files of a run's folder read besides evaluate.json and run.json
RECORDS = ("pretrain.json", "finetune.json", "pretrained_evaluate.json")
LOSS_LOGS = ("finetune_disp_per_epoch.tsv", "pretrain_disp_per_epoch.tsv")


def read_study(folder: Path) -> dict[str, dict]:
    """name -> entry of every finished run (and pretrained/, sgbm/) of a results folder; empty
    when it holds none."""
    study = {}
    for path in sorted(folder.glob("*/evaluate.json")):
        entry = {"metrics": json.loads(path.read_text())}
        if (path.parent / "run.json").is_file():
            entry["run"] = json.loads((path.parent / "run.json").read_text())
        for name in RECORDS:
            if (path.parent / name).is_file():
                entry[name] = json.loads((path.parent / name).read_text())
        for name in LOSS_LOGS:
            if (path.parent / name).is_file():
                entry[name] = read_loss(path.parent / name, "disp")
        study[path.parent.name] = entry
    return study


def read_loss(path: Path, column: str) -> list[tuple[int, float]]:
    """(step, value) rows of a DVCLive .tsv log."""
    with path.open() as handle:
        return [(int(row["step"]), float(row[column]))
                for row in csv.DictReader(handle, delimiter="\t")]


def records_of(study: dict, names=None) -> list[dict]:
    """The run.json records of a study's runs (of `names` only, when given)."""
    return [entry["run"] for name, entry in study.items()
            if "run" in entry and (names is None or name in names)]


def params_of(study: dict) -> dict | None:
    """The params the study's first run ran with (None when no run has a record)."""
    records = records_of(study)
    return records[0]["params"] if records else None


def machine_of(record: dict) -> str | None:
    """The machine a run record names, as one line (None where it names none)."""
    return machine_label(record["machine"]) if "machine" in record else None


def machines_of(study: dict, names=None) -> tuple[list[str], int]:
    """The machines the runs recorded (one line each, in run order) and how many runs
    recorded none."""
    machines = [machine_of(record) for record in records_of(study, names)]
    return list(dict.fromkeys(m for m in machines if m)), machines.count(None)


def precision_of(entry: dict) -> str | None:
    """The precision a run computed in: its phases' records ("fp32", "bf16"; "bf16, then fp32"
    where they differ), else its params' runtime.precision where that names one."""
    phases = [entry[name]["precision"] for name in ("pretrain.json", "finetune.json")
              if entry.get(name, {}).get("precision")]
    if phases:
        return ", then ".join(dict.fromkeys(phases))
    asked = entry.get("run", {}).get("params", {}).get("runtime", {}).get("precision")
    return asked if asked in ("fp32", "bf16", "fp16") else None


def run_class(entry: dict) -> str | None:
    """The compute class of a run (pipeline.machine.compute_class): its machine and precision."""
    return compute_class(entry.get("run", {}).get("machine"), precision_of(entry))


def recorded_nowhere(entry: dict) -> bool:
    """Whether a run's record names no machine at all (runs from before machine records)."""
    return "machine" not in entry.get("run", {})


def comparable(one: dict, two: dict) -> bool:
    """Whether two runs may be paired: one compute class, or neither recording its machine
    (such runs came from one session's queue, on one machine; their page says it)."""
    if recorded_nowhere(one) and recorded_nowhere(two):
        return True
    return run_class(one) is not None and run_class(one) == run_class(two)


def crossing_pairs(study: dict, names: list[tuple[str, str]]) -> list[str]:
    """'<run> (<class>) with <run> (<class>)' for each (run, run) of `names` that both finished
    and may not be paired (comparable)."""
    lines = []
    for one, two in names:
        if one in study and two in study and not comparable(study[one], study[two]):
            lines.append(f"{one} ({run_class(study[one]) or 'class not recorded'}) with {two} "
                         f"({run_class(study[two]) or 'class not recorded'})")
    return lines


def seed_names(study: dict, variant: str) -> dict[int, str]:
    """seed -> the name of `variant`'s runs named <variant>-seed<N> (the paper's ablations)."""
    return {seed_of(name, variant): name for name in study if seed_of(name, variant) is not None}


def by_seed(study: dict, variant: str) -> dict[int, dict]:
    """seed -> metrics of `variant`'s runs named <variant>-seed<N> (the paper's ablations)."""
    return records_by_key(study, seed_names(study, variant))


def records_by_key(study: dict, names: dict, record: str = "metrics") -> dict:
    """key -> `record` (evaluate.json's metrics, or e.g. "pretrained_evaluate.json") of the
    finished runs among `names` (key -> run name)."""
    return {key: study[name][record] for key, name in names.items()
            if name in study and record in study[name]}


def paired_records(study: dict, names: dict, base_names: dict,
                   record: str = "metrics") -> tuple[dict, dict, list[str]]:
    """The records of two sets of runs (key -> run name each) at the keys where both finished
    and may be paired (comparable), all in one compute class, and one line per pair left out
    (crossing_pairs', or a pair of another class than the comparison's). Where comparable
    pairs lie in several classes, the comparison keeps the class with the most pretraining
    seeds (then the most pairs): one comparison, one class."""
    keys = [key for key in names if key in base_names
            and record in study.get(names[key], {}) and record in study.get(base_names[key], {})]
    kept = [key for key in keys if comparable(study[names[key]], study[base_names[key]])]
    crossed = crossing_pairs(study, [(names[key], base_names[key]) for key in keys
                                     if key not in kept])
    by_class: dict[str | None, list] = {}
    for key in kept:
        by_class.setdefault(run_class(study[names[key]]), []).append(key)
    if len(by_class) > 1:
        chosen = max(by_class, key=lambda c: (len({pretraining_seed(k) for k in by_class[c]}),
                                              len(by_class[c])))
        crossed += [f"{names[key]} with {base_names[key]} "
                    f"({run_class(study[names[key]]) or 'class not recorded'}, not the "
                    f"comparison's {chosen or 'unrecorded class'})"
                    for key in kept if key not in by_class[chosen]]
        kept = by_class[chosen]
    return ({key: study[names[key]][record] for key in kept},
            {key: study[base_names[key]][record] for key in kept}, crossed)


def metrics_of(study: dict, name: str) -> dict | None:
    """The metrics of the run called `name`, None when it has not run."""
    return study.get(name, {}).get("metrics")


def mean_metrics(runs: dict) -> dict | None:
    """The mean over `runs` of every per-bin and all/fg/bg value (None when no run; a value is
    None where any run's is)."""
    if not runs:
        return None
    first = next(iter(runs.values()))
    mean = {}
    for key, value in first.items():
        if isinstance(value, dict):
            mean[key] = {k: (statistics.fmean(r[key][k] for r in runs.values())
                             if all(r[key][k] is not None for r in runs.values()) else None)
                         for k in value}
        else:
            mean[key] = value
    return mean
