"""The `lrstereo` console script lists every subcommand and runs one end to end."""

import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import pipeline.commands
from pipeline.cli import COMMANDS, build_parser

LRSTEREO = Path(sys.executable).parent / "lrstereo"


def test_every_command_module_is_listed_and_shown_in_help(capsys):
    # the command modules on disk, not a copy of the list: a new module must be registered
    modules = sorted(info.name for info in pkgutil.iter_modules(pipeline.commands.__path__))
    assert sorted(COMMANDS) == modules
    result = subprocess.run([str(LRSTEREO), "--help"], capture_output=True, text=True, check=True)
    parser = build_parser()
    for name in modules:
        module = importlib.import_module(f"pipeline.commands.{name}")
        assert callable(module.add_arguments) and callable(module.run)
        assert name in result.stdout
        with pytest.raises(SystemExit) as exit_info:
            parser.parse_args([name, "--help"])
        assert exit_info.value.code == 0
        assert capsys.readouterr().out.startswith(f"usage: lrstereo {name}")


def test_synth_then_stats_through_the_console_script(tmp_path):
    out = tmp_path / "bench"
    subprocess.run([str(LRSTEREO), "synth", "--out", str(out), "--num", "2", "--seed", "3",
                    "--height", "48", "--width", "128", "--quiet"], check=True)
    assert len(list((out / "image_2").glob("*.png"))) == 2
    stats = tmp_path / "stats.json"
    subprocess.run([str(LRSTEREO), "stats", "--root", str(out), "--out", str(stats)], check=True)
    assert '"images": 2' in stats.read_text()
