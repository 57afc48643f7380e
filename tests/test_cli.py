"""The `lrstereo` console script lists every subcommand and runs one end to end."""

import subprocess
import sys
from pathlib import Path

from pipeline.cli import COMMANDS

LRSTEREO = Path(sys.executable).parent / "lrstereo"


def test_help_lists_every_subcommand():
    result = subprocess.run([str(LRSTEREO), "--help"], capture_output=True, text=True, check=True)
    for name in ("synth", "stats", "evaluate", "predict"):
        assert name in COMMANDS
        assert name in result.stdout


def test_synth_then_stats_through_the_console_script(tmp_path):
    out = tmp_path / "bench"
    subprocess.run([str(LRSTEREO), "synth", "--out", str(out), "--num", "2", "--seed", "3",
                    "--height", "48", "--width", "128", "--quiet"], check=True)
    assert len(list((out / "image_2").glob("*.png"))) == 2
    stats = tmp_path / "stats.json"
    subprocess.run([str(LRSTEREO), "stats", "--root", str(out), "--out", str(stats)], check=True)
    assert '"images": 2' in stats.read_text()
