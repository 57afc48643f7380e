"""A copy of the pipeline at the tiny recipe's sizes (recipes/tiny.yaml) in its own git and DVC
repository: what the DVC tests, the queue benchmark and the fingerprint check run on.

    root = make_tiny_project(folder, env)        # git init, dvc init, one commit
    run(["dvc", "repro"], root, env)

The copy holds the library, the stage scripts, the recipes, the split lists and dvc.yaml, and a
params.yaml that is the project's with the tiny recipe applied (as `dvc exp run -S` would set
it): the stages, their params and DVC's behaviour are the project's own, on seconds of data.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from study.recipes import applied, recipe_overrides

PROJECT = Path(__file__).resolve().parents[1]
COPIED = ("pipeline", "stages", "scripts", "recipes", "data/splits")


def project_environment(**changes: str) -> dict[str, str]:
    """This process's environment for commands in a tiny project: this interpreter's folder
    first on PATH (its dvc and python), no DVC analytics, a git identity, and `changes`."""
    return dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
                DVC_NO_ANALYTICS="1", GIT_AUTHOR_NAME="tiny", GIT_AUTHOR_EMAIL="tiny@localhost",
                GIT_COMMITTER_NAME="tiny", GIT_COMMITTER_EMAIL="tiny@localhost", **changes)


# longer than any command of a tiny project takes on the slowest CPU kind here (minutes), so that
# a command that hangs fails with its output instead of holding its caller for good
COMMAND_TIMEOUT_S = 600


def run(args: list[str], cwd: Path, env: dict, timeout: float = COMMAND_TIMEOUT_S) -> str:
    """Run a command in the tiny project; RuntimeError with its output when it fails or runs
    past `timeout` seconds."""
    try:
        done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True,
                              check=False, timeout=timeout)
    except subprocess.TimeoutExpired as stopped:
        # what it printed so far (bytes here, whatever `text` says)
        printed = [text.decode(errors="replace") if isinstance(text, bytes) else text or ""
                   for text in (stopped.stdout, stopped.stderr)]
        raise RuntimeError(f"{' '.join(args)} still ran after {timeout:.0f} s in {cwd}, "
                           f"stopped:\n{printed[0][-3000:]}\n{printed[1][-3000:]}") from None
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed in {cwd}:\n{done.stdout[-3000:]}\n"
                           f"{done.stderr[-3000:]}")
    return done.stdout + done.stderr


def make_tiny_project(root: Path, env: dict, params_changes: dict | None = None) -> Path:
    """Lay the tiny copy of the project in `root` (created if missing) and commit it.
    params_changes: further overrides beside the tiny recipe's (flat keys, e.g.
    {"runtime.portable": False})."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for name in COPIED:
        shutil.copytree(PROJECT / name, root / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(PROJECT / "dvc.yaml", root / "dvc.yaml")
    overrides = {**recipe_overrides(PROJECT, "tiny"), **(params_changes or {})}
    params = applied(yaml.safe_load((PROJECT / "params.yaml").read_text()), overrides)
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    for command in (["git", "init", "-q"], ["dvc", "init", "-q"], ["git", "add", "-A"],
                    ["git", "commit", "-qm", "tiny pipeline"]):
        run(command, root, env)
    return root
