"""The house as documented (docs/ARCHITECTURE.md): the library knows nothing of DVC or
params.yaml, and every module name under pipeline/ says which room it is in."""

import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

PIPELINE = Path(__file__).resolve().parents[1] / "pipeline"
# the one sentence allowed: the package docstring saying the library does not depend on them
ALLOWED = {("__init__.py", "The library knows nothing of DVC or params.yaml")}


def test_importing_the_whole_library_loads_neither_dvc_nor_dvclive():
    script = (
        "import importlib, pkgutil, sys, pipeline\n"
        "for info in pkgutil.walk_packages(pipeline.__path__, 'pipeline.'):\n"
        "    importlib.import_module(info.name)\n"
        "print(sorted({name.split('.')[0] for name in sys.modules if name.startswith('dvc')}))\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            check=True)
    assert result.stdout.strip() == "[]"


def test_no_library_source_speaks_of_dvc_or_params_yaml():
    mentions = []
    for path in sorted(PIPELINE.rglob("*.py")):
        for number, line in enumerate(path.read_text().splitlines(), start=1):
            if re.search(r"dvc|params\.yaml|dvclive", line, re.IGNORECASE):
                relative = path.relative_to(PIPELINE)
                if not any(str(relative) == name and text in line for name, text in ALLOWED):
                    mentions.append(f"pipeline/{relative}:{number}: {line.strip()}")
    assert mentions == []


def test_module_names_do_not_repeat_within_the_library():
    names = Counter(path.name for path in PIPELINE.rglob("*.py") if path.name != "__init__.py")
    assert [name for name, count in names.items() if count > 1] == []
