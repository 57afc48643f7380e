"""The paper's ablations as DVC experiments on a profile, run one after another in this workspace.

    python scripts/ablation.py [--profile benchmark-long] [--parts variants depth lambda sweep sgbm]
                               [--seeds 0 1 2] [--only NAME ...] [--list]

Parts (the paper's tables; docs/RESULTS.md is made from them by scripts/report.py):
  variants  L_disp, L_disp + L_depth, L_disp + lambda fg/bg (lambda 0.6), once per seed
            (Tables 3-5, as paired differences: the variants of one seed share everything
            but the loss)
  depth     L_depth alone, first seed (Table 3)
  lambda    L_disp + lambda fg/bg over lambda in 0, 0.2, ..., 1.0, first seed (the lambda
            curve; lambda 0.6 is the variants part's run)
  sweep     L_disp + lambda fg/bg (lambda 0.6) with other depth ranges and betas, first seed
  sgbm      OpenCV StereoSGBM on the validation images, scored by `lrstereo evaluate`

Each experiment is `dvc exp run -n NAME -S <profile overrides> -S <its own>`, on params.yaml
as committed. Its metrics are then copied to results/ablation/<profile>/<NAME>/ with the params
it ran with: commit that folder (`git add results/ablation`), as the DVC experiments live only
in this clone. An experiment whose folder is complete is skipped, so an interrupted study goes on
where it stopped. At the end params.yaml is put back as committed; dvc.lock and the outputs stay
the last experiment's (`git checkout dvc.lock && dvc checkout` returns to the committed run), so
that the next part finds the shared pretraining up to date (DVC's run cache skips stages with
persistent outputs, as the training stages have).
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

PROJECT = Path(__file__).resolve().parents[1]
RESULTS = PROJECT / "results" / "ablation"
# the profile of the study of record (docs/RESULTS.md)
DEFAULT_PROFILE = "benchmark-long"
PARTS = ("variants", "depth", "lambda", "sweep", "sgbm")
LAMBDA_GRID = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
PAPER_LAMBDA = 0.6
# the sweep of the loss's depth range (m) and weight: does the far-range trade-off flatten?
SWEEP = ({"loss.beta": 0.3}, {"loss.beta": 3.0}, {"loss.depth_max": 200.0})
# files of a finished experiment's workspace copied into its results folder
EXPORTS = {
    "evaluate.json": "results/evaluate/metrics.json",
    "finetune.json": "results/finetune/metrics.json",
    "finetune_loss.tsv": "results/finetune/live/plots/metrics/train/loss.tsv",
    # L_disp's mean over each epoch: the convergence check of docs/RESULTS.md
    "finetune_disp_per_epoch.tsv": "results/finetune/live/plots/metrics/epoch/disp.tsv",
}
# the pretrained model's, once per profile (every experiment of a profile shares it)
PRETRAINED_EXPORTS = {
    "evaluate.json": "results/evaluate/pretrained/metrics.json",
    "pretrain.json": "results/pretrain/metrics.json",
    "pretrain_loss.tsv": "results/pretrain/live/plots/metrics/train/loss.tsv",
    "pretrain_disp_per_epoch.tsv": "results/pretrain/live/plots/metrics/epoch/disp.tsv",
}


def flatten(overrides: dict, prefix: str = "") -> dict[str, object]:
    """{"a": {"b": 1}} -> {"a.b": 1}: a profile's nested overrides as `dvc exp run -S` keys
    (dicts merge into params.yaml; any other value, lists included, replaces)."""
    flat = {}
    for key, value in overrides.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def load_profile(name: str) -> dict[str, object]:
    path = PROJECT / "profiles" / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in (PROJECT / "profiles").glob("*.yaml"))
        raise SystemExit(f"ablation: no profile {path}; profiles: {known}")
    return flatten(yaml.safe_load(path.read_text()) or {})


def fgbg(lam: float) -> dict[str, object]:
    return {"loss.variant": "disp+fgbg", "loss.lambda": lam}


def lambda_name(lam: float) -> str:
    return f"fgbg-l{lam:g}".replace(".", "")


def sweep_name(change: dict[str, object], seed: int) -> str:
    """fgbg-l06-beta03-seed0 for {"loss.beta": 0.3}: the run name of a sweep setting."""
    (key, value), = change.items()
    setting = f"{key.split('.')[1].replace('_', '')}{value:g}".replace(".", "")
    return f"{lambda_name(PAPER_LAMBDA)}-{setting}-seed{seed}"


def experiments(parts, seeds) -> list[tuple[str, dict[str, object]]]:
    """(name, overrides) of every DVC experiment of `parts`, in running order."""
    first = seeds[0]
    planned = []
    if "variants" in parts:
        for seed in seeds:
            for name, loss in (("disp", {"loss.variant": "disp"}),
                               ("disp-depth", {"loss.variant": "disp+depth"}),
                               (lambda_name(PAPER_LAMBDA), fgbg(PAPER_LAMBDA))):
                planned.append((f"{name}-seed{seed}", {**loss, "finetune.seed": seed}))
    if "depth" in parts:
        planned.append((f"depth-seed{first}", {"loss.variant": "depth", "finetune.seed": first}))
    if "lambda" in parts:
        for lam in LAMBDA_GRID:
            if lam != PAPER_LAMBDA or "variants" not in parts:
                planned.append((f"{lambda_name(lam)}-seed{first}",
                                {**fgbg(lam), "finetune.seed": first}))
    if "sweep" in parts:
        for change in SWEEP:
            planned.append((sweep_name(change, first),
                            {**fgbg(PAPER_LAMBDA), **change, "finetune.seed": first}))
    return planned


def run(args: list[str], **kwargs) -> subprocess.CompletedProcess:
    print("+", " ".join(args), flush=True)
    return subprocess.run(args, cwd=PROJECT, check=False, **kwargs)


def committed(path: str) -> str:
    return subprocess.run(["git", "show", f"HEAD:{path}"], cwd=PROJECT, check=True,
                          capture_output=True, text=True).stdout


def set_value(value: object) -> str:
    """A value in `-S key=value` form (YAML: lists as [a, b])."""
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("\n...")


def run_experiment(name: str, overrides: dict[str, object], profile: str) -> None:
    out = RESULTS / profile / name
    if (out / "run.json").is_file():
        print(f"ablation: {name}: done before ({out.relative_to(PROJECT)}), skipped")
        return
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

    out.mkdir(parents=True, exist_ok=True)
    for target, source in EXPORTS.items():
        shutil.copy(PROJECT / source, out / target)
    pretrained = RESULTS / profile / "pretrained"
    if not (pretrained / "evaluate.json").is_file():
        pretrained.mkdir(parents=True, exist_ok=True)
        for target, source in PRETRAINED_EXPORTS.items():
            shutil.copy(PROJECT / source, pretrained / target)
    record = {"name": name, "profile": profile, "overrides": overrides, "seconds": round(seconds),
              "commit": subprocess.run(["git", "rev-parse", "HEAD"], cwd=PROJECT, check=True,
                                       text=True, capture_output=True).stdout.strip(),
              "params": yaml.safe_load((PROJECT / "params.yaml").read_text())}
    (out / "run.json").write_text(json.dumps(record, indent=2) + "\n")
    print(f"ablation: {name}: {seconds:.0f} s, metrics in {out.relative_to(PROJECT)}")


def run_sgbm(profile: str) -> None:
    """StereoSGBM on the finetuning set's validation split, through `lrstereo evaluate`."""
    out = RESULTS / profile / "sgbm"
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
    parser.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2],
                        help="finetuning seeds of the variants part (the first for the others)")
    parser.add_argument("--only", nargs="+", metavar="NAME",
                        help="of the parts' experiments, run these only (names as --list prints)")
    parser.add_argument("--list", action="store_true", help="print the experiments, run nothing")
    args = parser.parse_args()

    profile = load_profile(args.profile)
    planned = [(name, {**profile, **overrides})
               for name, overrides in experiments(args.parts, args.seeds)]
    if args.only:
        unknown = sorted(set(args.only) - {name for name, _ in planned})
        if unknown:
            raise SystemExit(f"ablation: --only {' '.join(unknown)}: not an experiment of parts "
                             f"{' '.join(args.parts)} (see --list)")
        planned = [(name, overrides) for name, overrides in planned if name in args.only]
    if args.list:
        for name, overrides in planned:
            print(name, " ".join(f"{k}={set_value(v)}" for k, v in overrides.items()))
        return 0
    if planned and subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "params.yaml"],
                                  cwd=PROJECT, check=False).returncode != 0:
        raise SystemExit("ablation: params.yaml has uncommitted changes; experiments start from "
                         "the committed params.yaml: commit or stash them first")
    if "sgbm" in args.parts:
        run_sgbm(args.profile)
    try:
        for name, overrides in planned:
            run_experiment(name, overrides, args.profile)
    finally:
        (PROJECT / "params.yaml").write_text(committed("params.yaml"))
    print(f"ablation: done; commit results/ablation/{args.profile}, then: python scripts/report.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
