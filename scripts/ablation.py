"""The paper's ablations as DVC experiments on a profile, run one after another in this workspace.

    python scripts/ablation.py [--profile benchmark-long] [--parts variants depth lambda sweep sgbm]
                               [--seeds 0 1 2] [--only NAME ...] [--list]

Parts (the paper's tables; docs/RESULTS-<profile>.md is made from them by scripts/report.py):
  variants  L_disp, L_disp + L_depth, L_disp + lambda fg/bg (lambda 0.6), once per seed
            (Tables 3-5, as paired differences: the variants of one seed share everything
            but the loss)
  depth     L_depth alone, first seed (Table 3)
  lambda    L_disp + lambda fg/bg over lambda in 0, 0.2, ..., 1.0, first seed (the lambda
            curve; lambda 0.6 is the variants part's run)
  sweep     L_disp + lambda fg/bg (lambda 0.6) with other depth ranges and betas, first seed
  sgbm      OpenCV StereoSGBM on the validation images, scored by `lrstereo evaluate`
  precision runtime.precision fp32 and bf16, each seed's whole training (pretrain and
            finetune) at both (not run by default; `--profile default --parts precision`)
  decisive  the decisive study (study/decisive.py; `--profile decisive --parts decisive`):
            each variant pretrained with its own loss from 2 seeds, finetuned from 3;
            lambda tuned on a held-out part of the training pairs; the mask controls; sparse
            ground truth. Its parts alone: tuning, main, controls, sparse. The fg/bg runs
            are planned once the tuning has chosen lambda, so one call runs them all

Each experiment is `dvc exp run -n NAME -S <profile overrides> -S <its own>`, on params.yaml
as committed. Its metrics are then copied to results/ablation/<profile>/<NAME>/ with run.json
(the params it ran with, its time and the machine it ran on): commit that folder (`git add
results/ablation`), as the DVC experiments live only in this clone. An experiment whose folder
is complete is skipped, so an interrupted study goes on where it stopped. To stop a study
between two experiments, create the file results/ablation/<profile>/STOP: the running
experiment finishes and is exported, the next does not start (the file is removed). At the end
params.yaml is put back as committed; dvc.lock and the outputs stay the last experiment's
(`git checkout dvc.lock && dvc checkout` returns to the committed run), so that the next part
finds the shared pretraining up to date (DVC's run cache skips stages with persistent outputs,
as the training stages have). The plan, the run names and the exported files are
study.experiments'; this command runs them.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from pipeline.machine import machine_description
from study import decisive
from study.experiments import (
    DEFAULT_PARTS,
    DEFAULT_PROFILE,
    ERROR_MAP,
    EXPORTS,
    PARTS,
    PRETRAINED_EXPORTS,
    experiments,
    only,
    profile_overrides,
    results_folder,
    set_value,
    with_profile,
)

PROJECT = Path(__file__).resolve().parents[1]
# `--parts decisive`: all of the decisive study's parts
DECISIVE = "decisive"


def run(args: list[str], **kwargs) -> subprocess.CompletedProcess:
    print("+", " ".join(args), flush=True)
    return subprocess.run(args, cwd=PROJECT, check=False, **kwargs)


def committed(path: str) -> str:
    return subprocess.run(["git", "show", f"HEAD:{path}"], cwd=PROJECT, check=True,
                          capture_output=True, text=True).stdout


def is_done(name: str, profile: str) -> bool:
    return (results_folder(PROJECT, profile) / name / "run.json").is_file()


def run_experiment(name: str, overrides: dict[str, object], profile: str,
                   shared_pretraining: bool = True) -> None:
    out = results_folder(PROJECT, profile) / name
    (PROJECT / "params.yaml").write_text(committed("params.yaml"))
    # a DVC experiment of this name left by an interrupted study would refuse the new one
    run(["dvc", "exp", "remove", name], capture_output=True)
    command = ["dvc", "exp", "run", "-n", name]
    for key, value in overrides.items():
        command += ["-S", f"{key}={set_value(value)}"]
    start = time.monotonic()
    if run(command).returncode != 0:
        raise SystemExit(f"ablation: experiment {name} failed (see above); fix and run again")
    seconds = time.monotonic() - start
    export(out, profile, shared_pretraining, error_map=decisive.pictured(name))
    record = run_record(name, profile, overrides, seconds,
                        json.loads((out / "finetune.json").read_text())["device"])
    (out / "run.json").write_text(json.dumps(record, indent=2) + "\n")
    print(f"ablation: {name}: {seconds:.0f} s, metrics in {out.relative_to(PROJECT)}")


def export(out: Path, profile: str, shared_pretraining: bool, error_map: bool) -> None:
    """Copy the finished experiment's metrics into `out` (and its first error map where the
    report shows it), and, where the profile's runs share one pretraining, the pretrained
    model's into its pretrained/ the first time."""
    out.mkdir(parents=True, exist_ok=True)
    for target, source in EXPORTS.items():
        shutil.copy(PROJECT / source, out / target)
    folder, suffix = ERROR_MAP
    maps = sorted((PROJECT / folder).glob(f"*{suffix}"))
    if error_map and maps:
        shutil.copy(maps[0], out / f"error_{maps[0].name.removesuffix(suffix)}.png")
    if not shared_pretraining:
        return
    pretrained = results_folder(PROJECT, profile) / "pretrained"
    if not (pretrained / "evaluate.json").is_file():
        pretrained.mkdir(parents=True, exist_ok=True)
        for target, source in PRETRAINED_EXPORTS.items():
            shutil.copy(PROJECT / source, pretrained / target)


def run_record(name: str, profile: str, overrides: dict[str, object], seconds: float,
               device: str) -> dict:
    """run.json: what the experiment ran (overrides, commit, params), what it took and where
    (the machine; `device`: the one the training stage used, from its metrics). torch's
    threads are this process's: the stages run in its environment (OMP_NUM_THREADS and all)."""
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=PROJECT, check=True, text=True,
                            capture_output=True).stdout.strip()
    return {"name": name, "profile": profile, "overrides": overrides, "seconds": round(seconds),
            "commit": commit, "params": yaml.safe_load((PROJECT / "params.yaml").read_text()),
            "machine": machine_description(device)}


def run_sgbm(profile: str) -> None:
    """StereoSGBM on the finetuning set's validation split, through `lrstereo evaluate`."""
    out = results_folder(PROJECT, profile) / "sgbm"
    if (out / "evaluate.json").is_file():
        print("ablation: sgbm: done before, skipped")
        return
    data = yaml.safe_load(committed("params.yaml"))["data"]["finetune"]
    split = ["--split", data["val_split"]] if data.get("val_split") else []
    with tempfile.TemporaryDirectory() as predictions:
        for command in (["lrstereo", "sgbm", "--root", data["root"], *split, "--out", predictions],
                        ["lrstereo", "evaluate", "--pred", predictions, "--gt", data["root"],
                         *split, "--out", str(out / "evaluate.json")]):
            if run(command).returncode != 0:
                raise SystemExit("ablation: sgbm failed (see above)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default=DEFAULT_PROFILE, help="profiles/<name>.yaml")
    parser.add_argument("--parts", nargs="+", choices=[*PARTS, DECISIVE, *decisive.PARTS],
                        default=list(DEFAULT_PARTS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2],
                        help="finetuning seeds of the variants part (the first for the others)")
    parser.add_argument("--only", nargs="+", metavar="NAME",
                        help="of the parts' experiments, run these only (names as --list prints)")
    parser.add_argument("--list", action="store_true", help="print the experiments, run nothing")
    parser.add_argument("--estimate", action="store_true",
                        help="the decisive study's training cost at the default run's "
                             "measured seconds per step; run nothing")
    args = parser.parse_args()

    try:
        profile = profile_overrides(PROJECT, args.profile)
    except FileNotFoundError as missing:
        raise SystemExit(f"ablation: {missing}") from None
    paper_parts = [part for part in args.parts if part in PARTS]
    decisive_parts = decisive.PARTS if DECISIVE in args.parts else \
        [part for part in args.parts if part in decisive.PARTS]

    def plan() -> list[tuple[str, dict[str, object]]]:
        """The runs of the parts; the decisive study's fg/bg runs once lambda is chosen."""
        planned = experiments(paper_parts, args.seeds)
        if decisive_parts:
            folder = results_folder(PROJECT, args.profile)
            planned += decisive.experiments(decisive_parts, decisive.chosen_lambda(folder),
                                            fg_lam=decisive.fg_lambda(folder))
        planned = with_profile(planned, profile)
        if args.only:
            try:
                planned = only(planned, args.only)
            except ValueError as unknown:
                raise SystemExit(f"ablation: --only {unknown}: not an experiment of parts "
                                 f"{' '.join(args.parts)} (see --list)") from None
        return planned

    planned = plan()
    if args.estimate:
        print(decisive.estimate(PROJECT, profile, decisive_parts or decisive.PARTS, args.only))
        return 0
    if args.list:
        for name, overrides in planned:
            print(name, " ".join(f"{k}={set_value(v)}" for k, v in overrides.items()))
        if decisive_parts and decisive.chosen_lambda(results_folder(PROJECT, args.profile)) is None:
            print("(the fg/bg runs of the decisive study follow once its tuning has chosen lambda)")
        return 0
    if planned and subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "params.yaml"],
                                  cwd=PROJECT, check=False).returncode != 0:
        raise SystemExit("ablation: params.yaml has uncommitted changes; experiments start from "
                         "the committed params.yaml: commit or stash them first")
    if "sgbm" in args.parts:
        run_sgbm(args.profile)
    try:
        # one run at a time, planning again after each: the tuning's end makes the decisive
        # study's fg/bg runs plannable, and they take their place in the order at once
        stop = results_folder(PROJECT, args.profile) / "STOP"
        for name, _ in planned:
            if is_done(name, args.profile):
                print(f"ablation: {name}: done before "
                      f"({results_folder(PROJECT, args.profile).relative_to(PROJECT)}/{name}), "
                      "skipped")
        while todo := [run for run in planned if not is_done(run[0], args.profile)]:
            if stop.is_file():
                stop.unlink()
                print(f"ablation: {stop.relative_to(PROJECT)} found: stopped before {todo[0][0]} "
                      f"({len(todo)} experiment(s) left); run the same command to go on")
                break
            name, overrides = todo[0]
            run_experiment(name, overrides, args.profile, shared_pretraining=not decisive_parts)
            planned = plan()
    finally:
        (PROJECT / "params.yaml").write_text(committed("params.yaml"))
    report = "decisive_report.py" if decisive_parts else f"report.py --profile {args.profile}"
    print(f"ablation: done; commit results/ablation/{args.profile}, then: python scripts/{report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
