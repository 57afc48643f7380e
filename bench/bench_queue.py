"""The study runner on DVC's queue (`dvc queue start -j 1`) against the former loop of
`dvc exp run` in the workspace, one experiment after another: wall seconds for the same runs.

    python bench/bench_queue.py [--experiments 2] [--repeats 2] [--output bench/results/queue.json]

Both sides run finetuning experiments (`-S loss.lambda=...`, each lambda new, so DVC's run cache
never hands one side the other's result) on a copy of the pipeline at the tiny recipe's sizes
(recipes/tiny.yaml) in a temporary git repository, after one `dvc repro` there: the comparison is of what DVC adds around the
training (the queue copies the repository into a temporary workspace per experiment and
restores the unchanged stages there), which weighs most where the training is short. The two
sides alternate, the order flipping every repeat.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml
from common import PROJECT, machine_description, write_report

from study.recipes import applied, recipe_overrides, set_flags
from study.runner import DONE, experiments_state


def run(args: list[str], cwd: Path, env: dict) -> None:
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"bench_queue: {' '.join(args)} failed:\n{done.stderr[-2000:]}")


def tiny_project(root: Path, env: dict) -> None:
    for name in ("pipeline", "stages", "recipes", "data/splits"):
        shutil.copytree(PROJECT / name, root / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(PROJECT / "dvc.yaml", root / "dvc.yaml")
    params = applied(yaml.safe_load((PROJECT / "params.yaml").read_text()),
                     recipe_overrides(PROJECT, "tiny"))
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    for command in (["git", "init", "-q"], ["dvc", "init", "-q"], ["git", "add", "-A"],
                    ["git", "commit", "-qm", "tiny"], ["dvc", "repro", "-q"], ["git", "add", "-A"],
                    ["git", "commit", "-qm", "repro"]):
        run(command, root, env)


def loop(root: Path, env: dict, lambdas: list[float], tag: str) -> float:
    """The former runner: one `dvc exp run` after another in the workspace."""
    started = time.perf_counter()
    for k, lam in enumerate(lambdas):
        run(["dvc", "exp", "run", "-q", "-n", f"{tag}{k}", *set_flags({"loss.lambda": lam})],
            root, env)
    seconds = time.perf_counter() - started
    run(["git", "checkout", "--", "params.yaml", "dvc.lock"], root, env)
    run(["dvc", "checkout", "-q"], root, env)
    return seconds


def queue(root: Path, env: dict, lambdas: list[float], tag: str) -> float:
    """The runner now: queue them all, one worker, until every one has finished."""
    started = time.perf_counter()
    names = [f"{tag}{k}" for k in range(len(lambdas))]
    for name, lam in zip(names, lambdas):
        run(["dvc", "exp", "run", "--queue", "-q", "-n", name, *set_flags({"loss.lambda": lam})],
            root, env)
    run(["dvc", "queue", "start", "-j", "1"], root, env)
    while True:
        states = experiments_state(root)
        if all(states.get(name, {}).get("state") == DONE for name in names):
            return time.perf_counter() - started
        if any(states.get(name, {}).get("state") == "failed" for name in names):
            raise SystemExit("bench_queue: a queued experiment failed (dvc queue logs NAME)")
        time.sleep(1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiments", type=int, default=2, help="experiments per side")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--output", type=Path, default=PROJECT / "bench/results/queue.json")
    args = parser.parse_args()
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
               DVC_NO_ANALYTICS="1", GIT_AUTHOR_NAME="b", GIT_AUTHOR_EMAIL="b@b",
               GIT_COMMITTER_NAME="b", GIT_COMMITTER_EMAIL="b@b")
    os.environ.update(env)  # study.runner's `dvc exp show` too: the venv's dvc, no analytics
    seconds = {"loop": [], "queue -j 1": []}
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        tiny_project(root, env)
        count = 0
        for repeat in range(args.repeats):
            sides = [("loop", loop), ("queue -j 1", queue)]
            for name, side in (sides if repeat % 2 == 0 else sides[::-1]):
                lambdas = [round(0.05 + 0.01 * (count + k), 2) for k in range(args.experiments)]
                count += args.experiments
                seconds[name].append(side(root, env, lambdas, f"r{repeat}{name[0]}"))
                print(f"{name}: {seconds[name][-1]:.1f} s for {args.experiments} experiments",
                      flush=True)
    report = {"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
              "machine": machine_description(), "experiments_per_side": args.experiments,
              "seconds": seconds,
              "per_experiment_median_s": {name: sorted(values)[len(values) // 2] /
                                          args.experiments for name, values in seconds.items()}}
    write_report(args.output, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
