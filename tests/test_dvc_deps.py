"""dvc.yaml declares every project module a stage imports, so editing one reruns the stage.

The import closure of a stage script is computed from the source (every `import` statement,
at any depth, followed through the project's own modules and packages) and compared with the
stage's `deps`: a module no dep covers would leave the stage's results stale while
`dvc status` says all is up to date.
"""

import ast
from pathlib import Path

import yaml

PROJECT = Path(__file__).resolve().parents[1]


def module_file(name: str, search_dirs) -> Path | None:
    """The file of the project module `name` (a package's __init__.py), or None if not ours."""
    parts = name.split(".")
    for base in search_dirs:
        path = base.joinpath(*parts)
        if (path / "__init__.py").is_file():
            return path / "__init__.py"
        if path.with_suffix(".py").is_file():
            return path.with_suffix(".py")
    return None


def imported_names(path: Path, root: Path) -> set[str]:
    """Every module name an import statement in `path` may load, including its parents."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from the file's package upwards
                package = path.parent
                for _ in range(node.level - 1):
                    package = package.parent
                base = ".".join(package.relative_to(root).parts + ((node.module,) if node.module else ()))
            else:
                base = node.module
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)  # may be submodules
    with_parents = set()
    for name in names:
        parts = name.split(".")
        with_parents.update(".".join(parts[:i]) for i in range(1, len(parts) + 1))
    return with_parents


def import_closure(script: Path, root: Path) -> set[Path]:
    """The project files `python script` executes: the script and every module it imports,
    found as Python finds them (the script's folder first, then the project root)."""
    search_dirs = (script.parent, root)
    seen, todo = set(), [script]
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        for name in imported_names(path, root):
            found = module_file(name, search_dirs)
            if found is not None:
                todo.append(found)
    return {path.relative_to(root) for path in seen}


def uncovered(closure, deps) -> list[str]:
    """The files of `closure` no dep path (a file, or a folder above it) covers."""
    dep_paths = [Path(dep) for dep in deps if "${" not in dep]
    return sorted(str(path) for path in closure
                  if not any(path == dep or dep in path.parents for dep in dep_paths))


def stages_of(dvc_yaml: Path) -> dict[str, dict]:
    """Each stage's definition; a foreach stage by its `do` template."""
    stages = yaml.safe_load(dvc_yaml.read_text())["stages"]
    return {name: stage.get("do", stage) for name, stage in stages.items()}


def stage_script(stage: dict, root: Path) -> Path:
    scripts = [word for word in stage["cmd"].split() if word.endswith(".py")]
    assert len(scripts) == 1, f"cannot tell the script of `{stage['cmd']}`"
    return root / scripts[0]


def test_every_stage_depends_on_every_module_it_imports():
    missing = {}
    for name, stage in stages_of(PROJECT / "dvc.yaml").items():
        closure = import_closure(stage_script(stage, PROJECT), PROJECT)
        assert Path("pipeline/errors.py") in closure  # the walk reaches the library
        gaps = uncovered(closure, stage["deps"])
        if gaps:
            missing[name] = gaps
    assert not missing, f"dvc.yaml deps miss imported modules: {missing}"


def test_the_closure_finds_imports_inside_functions_and_relative_ones(tmp_path):
    (tmp_path / "stages").mkdir()
    package = tmp_path / "lib"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "near.py").write_text("from . import far\n")
    (package / "far.py").write_text("X = 1\n")
    (package / "lazy.py").write_text("Y = 2\n")
    (tmp_path / "stages" / "helpers.py").write_text("")
    script = tmp_path / "stages" / "run.py"
    script.write_text("import helpers\nfrom lib import near\n\n"
                      "def main():\n    from lib.lazy import Y\n    return Y\n")
    closure = import_closure(script, tmp_path)
    assert closure == {Path(p) for p in ("stages/run.py", "stages/helpers.py", "lib/__init__.py",
                                         "lib/near.py", "lib/far.py", "lib/lazy.py")}
    assert uncovered(closure, ["stages/run.py", "lib", "${item.root}"]) == ["stages/helpers.py"]


def test_the_training_stages_declare_their_model_and_keep_their_work_files_out_of_dvc():
    """model.pt is the stage's output; the checkpoint is a work file outside DVC (a persistent
    output would stop DVC's run cache from restoring a finished training)."""
    from pipeline.engine.training_checkpoint import CHECKPOINT_NAME, MODEL_NAME

    stages = stages_of(PROJECT / "dvc.yaml")
    for phase in ("pretrain", "finetune"):
        outs = {next(iter(out)) if isinstance(out, dict) else out for out in stages[phase]["outs"]}
        assert f"models/{phase}/{MODEL_NAME}" in outs
        assert f"models/{phase}/{CHECKPOINT_NAME}" not in outs
        persistent = [out for out in stages[phase]["outs"]
                      if isinstance(out, dict) and next(iter(out.values())).get("persist")]
        assert persistent == []
