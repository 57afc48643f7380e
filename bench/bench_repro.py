"""Benchmark: the default `dvc repro`, wall time per stage, then one `dvc exp run -S ...`.

In a fresh `git clone` of the repository (its committed HEAD: uncommitted changes are not in
it) under a temporary folder: runs every stage with `dvc repro --single-item <stage>` in the
order of `dvc stage list` (dvc.yaml's order, which is the DAG's), timing each, then commits the
lock file and times `dvc exp run -S loss.lambda=0.8` (only pretrain, finetune and evaluate
depend on the loss section). The venv's bin goes first on PATH so that stages' `python` is the
venv's. Results: bench/results/repro.json. The full default run takes about 15 minutes of both
cores:

    .venv/bin/python bench/bench_repro.py

`--set KEY=VALUE` edits the clone's params.yaml before anything runs (a smoke test with tiny
sizes; see bench/README.md), `--keep` leaves the clone in place to look at.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml
from bench_common import PROJECT, machine_description, write_report

DEFAULT_OUTPUT = PROJECT / "bench" / "results" / "repro.json"
DEFAULT_EXPERIMENT = ["loss.lambda=0.8"]


def run_timed(command: list[str], cwd: Path, env: dict) -> dict:
    """Run `command`; its wall time, its children's CPU time, its exit status and output tail."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    completed = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True,
                               check=False)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    output = completed.stdout + completed.stderr
    return {
        "command": " ".join(command),
        "wall_s": wall,
        "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
        "returncode": completed.returncode,
        "output_tail": output[-2000:],
        "output": output,
    }


def check(result: dict) -> None:
    if result["returncode"] != 0:
        raise SystemExit(f"`{result['command']}` failed ({result['returncode']}):\n"
                         f"{result['output_tail']}")


def set_nested(params: dict, dotted_key: str, value) -> None:
    """params['a']['b'] = value for 'a.b'; the key must exist (as `dvc exp run -S` requires)."""
    *parents, last = dotted_key.split(".")
    node = params
    for part in parents:
        if not isinstance(node.get(part), dict):
            raise SystemExit(f"--set {dotted_key}: params.yaml has no section {part!r} there")
        node = node[part]
    if last not in node:
        raise SystemExit(f"--set {dotted_key}: params.yaml has no key {last!r}; check the name")
    node[last] = value


def apply_overrides(params_path: Path, overrides: list[str]) -> None:
    params = yaml.safe_load(params_path.read_text())
    for override in overrides:
        key, separator, text = override.partition("=")
        if not separator:
            raise SystemExit(f"--set {override!r}: write KEY=VALUE, e.g. model.maxdisp=32")
        set_nested(params, key, yaml.safe_load(text))
    params_path.write_text(yaml.safe_dump(params, sort_keys=False))


def environment(scratch: Path) -> dict:
    venv_bin = Path(sys.executable).parent
    return dict(
        os.environ,
        PATH=f"{venv_bin}{os.pathsep}{os.environ['PATH']}",
        DVC_NO_ANALYTICS="1",
        DVC_SITE_CACHE_DIR=str(scratch / "dvc-site-cache"),
        GIT_AUTHOR_NAME="bench", GIT_AUTHOR_EMAIL="bench@localhost",
        GIT_COMMITTER_NAME="bench", GIT_COMMITTER_EMAIL="bench@localhost",
    )


def headline_metrics(clone: Path) -> dict:
    """What the repro gave, for comparing recipes: the finetuned model's D1 and EPE (all, fg,
    bg) on the validation split and each mask cache's foreground IoU, from the clone's metrics."""
    evaluation = json.loads((clone / "results/evaluate/metrics.json").read_text())
    masks = {path.parent.name: json.loads(path.read_text())["foreground_iou"]
             for path in sorted((clone / "results/masks").glob("*/metrics.json"))}
    return {"d1": evaluation["d1"], "epe": evaluation["epe"], "mask_foreground_iou": masks}


def benchmark(args, scratch: Path) -> dict:
    env = environment(scratch)
    clone = scratch / "repo"
    check(run_timed(["git", "clone", "-q", str(args.source), str(clone)], scratch, env))
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=clone, capture_output=True,
                            text=True, check=True).stdout.strip()
    if args.set:
        apply_overrides(clone / "params.yaml", args.set)
        check(run_timed(["git", "commit", "-qam", "bench: params overrides"], clone, env))

    listing = run_timed(["dvc", "stage", "list", "--name-only"], clone, env)
    check(listing)
    stages = [line.strip() for line in listing["output"].splitlines() if line.strip()]
    print(f"clone of {args.source} at {commit[:10]} in {clone}; stages: {', '.join(stages)}")

    timings = []
    for stage in stages:
        result = run_timed(["dvc", "repro", "--single-item", stage], clone, env)
        check(result)
        timings.append({"stage": stage, "wall_s": result["wall_s"], "cpu_s": result["cpu_s"]})
        print(f"{stage:>16}: {result['wall_s']:7.1f} s wall, {result['cpu_s']:7.1f} s CPU")
    total = sum(timing["wall_s"] for timing in timings)
    print(f"{'dvc repro':>16}: {total:7.1f} s wall in all")
    # what the run changed in the clone: nothing, where the committed dvc.lock and results are
    # what this machine produces (the portable mode, on a kind whose fingerprint agrees)
    changed = subprocess.run(["git", "status", "--porcelain"], cwd=clone, capture_output=True,
                             text=True, check=True).stdout.splitlines()
    print(f"git status after dvc repro: {'clean' if not changed else ', '.join(changed)}")

    validation = headline_metrics(clone)
    if changed:  # the experiment starts from a committed workspace
        check(run_timed(["git", "add", "-A"], clone, env))
        check(run_timed(["git", "commit", "-qm", "bench: repro outputs"], clone, env))
    command = ["dvc", "exp", "run"] + [part for item in args.exp_set for part in ("-S", item)]
    experiment = run_timed(command, clone, env)
    check(experiment)
    reran = re.findall(r"Running stage '([^']+)'", experiment["output"])
    print(f"{' '.join(command)}: {experiment['wall_s']:.1f} s wall; reran {', '.join(reran)}")

    return {
        "machine": {**machine_description(), "platform": platform.platform()},
        "runtime_portable": yaml.safe_load((clone / "params.yaml").read_text())["runtime"].get(
            "portable", False),
        "source": str(args.source),
        "commit": commit,
        "overrides": args.set,
        "stages": timings,
        "repro_wall_s": total,
        "changed_after_repro": changed,
        "validation": validation,
        "experiment": {"command": " ".join(command), "wall_s": experiment["wall_s"],
                       "cpu_s": experiment["cpu_s"], "stages_rerun": reran},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, default=PROJECT,
                        help="the repository to clone (its committed HEAD)")
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                        help="params.yaml overrides applied in the clone before the run")
    parser.add_argument("--exp-set", nargs="+", default=DEFAULT_EXPERIMENT, metavar="KEY=VALUE",
                        help="the -S overrides of the timed `dvc exp run`")
    parser.add_argument("--workdir", type=Path, default=None,
                        help="where to make the temporary clone (default: the system temp dir)")
    parser.add_argument("--keep", action="store_true", help="leave the clone in place")
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()

    scratch = Path(tempfile.mkdtemp(prefix="bench-repro-", dir=args.workdir))
    try:
        report = benchmark(args, scratch)
    finally:
        if args.keep:
            print(f"kept {scratch}")
        else:
            shutil.rmtree(scratch, ignore_errors=True)
    write_report(args.output, report)


if __name__ == "__main__":
    main()
