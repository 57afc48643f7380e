"""What every checkpoint file of the project shares: atomic saves, RNG states, settings diffs.

The trainings (`pipeline.engine.training_checkpoint`) and the detector's training and weights
(`pipeline.masks`) write their files through these, so a save killed midway never leaves a
truncated file, and a resume check names the settings that changed the same way everywhere.
"""

from __future__ import annotations

from pathlib import Path

import torch

from pipeline.output_files import write_file


def atomic_torch_save(obj, path) -> None:
    """torch.save through pipeline.output_files.write_file: to a temporary file in the same
    folder, flushed to disk, then renamed over `path`, so a run killed (or a machine losing
    power) while saving keeps the previous file. A save that fails removes its temporary; an
    OSError (a full disk, a read-only folder) becomes OutputFileError naming `path`."""

    def save(temporary: Path) -> None:
        # Through a file handle: saved to a path, torch names the archive inside after the
        # file, and the temporary's name (with its process id) would change the bytes.
        with open(temporary, "wb") as handle:
            torch.save(obj, handle)

    write_file(path, save)


def set_python_random_state(generator, state) -> None:
    """`generator.setstate(state)` for the `random` module or a `random.Random`, with `state`
    as a weights_only torch.load gives it back (the inner tuple comes back a list)."""
    version, internal, gauss_next = state
    generator.setstate((version, tuple(internal), gauss_next))


def differing_settings(stored: dict, current: dict) -> list[str]:
    """The keys, sorted, whose values differ between a checkpoint's settings and the run's
    (a key present on one side only counts as differing)."""
    return sorted(key for key in set(stored) | set(current) if stored.get(key) != current.get(key))
