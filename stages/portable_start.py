"""The first thing a stage script does: where params.yaml turns `runtime.portable` on and this
process lacks its pins, start the stage again with them before torch and numpy load.

The libraries read the pins only when they load (pipeline.portable), so a stage that found out
after its imports would pay for them twice. This reads one key with plain YAML and nothing
else; a params.yaml it cannot read is left to the stage's own checks
(stage_params.apply_runtime_settings, which pins too where this did not, or names what is
wrong).
"""

from __future__ import annotations

from pathlib import Path

import yaml

from pipeline.portable import portable_in_force, restart_with_pins

PARAMS_FILE = Path("params.yaml")


def start_pinned_if_portable(module_name: str) -> None:
    """Called at the top of a stage script with its `__name__`: a no-op where the script is
    imported (by the tests or params_check), not run."""
    if module_name != "__main__" or portable_in_force():
        return
    try:
        runtime = yaml.safe_load(PARAMS_FILE.read_text()).get("runtime")
    except (OSError, yaml.YAMLError, AttributeError):
        return
    if isinstance(runtime, dict) and runtime.get("portable") is True:
        restart_with_pins("runtime.portable")
