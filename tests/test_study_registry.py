"""The studies' registry: every folder study/<name>/ with a STUDY is a study that
scripts/studies.py and scripts/report.py serve, and adding one takes its folder and its recipe,
nothing else (shown on a copy of the study package with a tiny study added)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from study.registry import studies, study_of_part, study_of_recipe

PROJECT = Path(__file__).resolve().parents[1]

TINY_STUDY = '''"""A tiny study: one run per seed at lambda 0.5; its page lists each run's D1 all."""

from pathlib import Path

from study.face import Study
from study.layout import results_folder, run_name
from study.pages import write_page
from study.runs import read_study


def plan(parts, seeds, folder):
    return [(run_name("half", seed), {"loss.lambda": 0.5, "finetune.seed": seed})
            for seed in seeds] if "half" in parts else []


def write(project: Path, recipe: str, out=None) -> Path:
    study = read_study(results_folder(project, recipe))
    lines = ["# Tiny", ""] + [f"- {name}: D1 all {entry['metrics']['d1']['all']:.2f} %"
                              for name, entry in study.items()]
    return write_page(project, out or project / "docs" / "TINY.md", "\\n".join(lines) + "\\n")


STUDY = Study(name="tiny", recipe="tiny-study", parts=("half",), default_parts=("half",),
              plan=plan, page=write)
'''


def test_every_study_folder_is_registered_and_each_part_has_one_study():
    registered = studies()
    assert {"ablations", "decisive", "precision"} <= set(registered)
    parts = [part for study in registered.values() for part in study.parts]
    assert len(parts) == len(set(parts)), parts
    assert study_of_part("sgbm").name == "ablations" and study_of_part("seed2").name == "decisive"
    assert study_of_recipe("decisive").name == "decisive" and study_of_recipe("nothing") is None


def test_a_new_study_is_its_folder_and_its_recipe(tmp_path):
    project = tmp_path / "project"
    shutil.copytree(PROJECT / "study", project / "study",
                    ignore=shutil.ignore_patterns("__pycache__"))
    (project / "scripts").mkdir()
    for script in ("studies.py", "report.py"):
        shutil.copy(PROJECT / "scripts" / script, project / "scripts" / script)
    # the new study: its folder and its recipe, nothing else edited
    (project / "study" / "tiny").mkdir()
    (project / "study" / "tiny" / "__init__.py").write_text(TINY_STUDY)
    (project / "recipes").mkdir()
    (project / "recipes" / "tiny-study.yaml").write_text("pretrain:\n  epochs: 1\n")
    # one run as `studies.py run` exports it
    run = project / "results" / "ablation" / "tiny-study" / "half-seed0"
    run.mkdir(parents=True)
    (run / "evaluate.json").write_text(json.dumps({"d1": {"all": 12.5}}))
    env = dict(os.environ, PYTHONPATH=str(project))  # the copy's study package first

    def command(script, *args):
        done = subprocess.run([sys.executable, str(project / "scripts" / script), *args],
                              cwd=project, env=env, capture_output=True, text=True, timeout=300,
                              check=False)
        assert done.returncode == 0, done.stderr
        return done.stdout

    listed = command("studies.py", "list", "--recipe", "tiny-study", "--seeds", "0", "1")
    # the recipe's overrides first, then the run's own
    assert listed.splitlines() == ["half-seed0 pretrain.epochs=1 loss.lambda=0.5 finetune.seed=0",
                                   "half-seed1 pretrain.epochs=1 loss.lambda=0.5 finetune.seed=1"]
    assert "tiny" in command("report.py", "--help")
    assert "wrote docs/TINY.md" in command("report.py", "tiny")
    assert (project / "docs" / "TINY.md").read_text() == "# Tiny\n\n- half-seed0: D1 all 12.50 %\n"
