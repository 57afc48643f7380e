"""`lrstereo`: the library's jobs from the command line.

Each subcommand lives in its own module under `pipeline/commands/` with two functions:
`add_arguments(parser)` and `run(args)`. This file only lists them.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from pipeline.errors import exit_code_of

# name -> one-line help; the module is pipeline.commands.<name>
COMMANDS = {
    "synth": "render the embedded synthetic driving-stereo benchmark (KITTI 2015 layout)",
    "stats": "pixel statistics of a dataset: fg/bg x near/far shares (paper Table 1)",
    "evaluate": "evaluate a folder of predicted disparity PNGs against KITTI-layout ground truth",
    "predict": "predict disparity (and depth, point cloud) of one stereo pair or many (folders, globs, a KITTI root)",
    "sgbm": "OpenCV StereoSGBM disparities of a KITTI-layout set (the classical baseline)",
    "masks": "vehicle masks of a folder of images (HDF5, the masks stage's format)",
    "export": "export a trained model.pt to ONNX, checked against PyTorch with onnxruntime",
    "summary": "evaluation metrics side by side (D1, EPE, depth EPE per bin), a screen wide",
}


def build_parser(commands=COMMANDS) -> argparse.ArgumentParser:
    """The parser of every subcommand; only those in `commands` get their arguments. Each
    of those imports its module, and some import torch (seconds), so `main` gives only the
    one it runs: `lrstereo summary` and `lrstereo --help` start in a fraction of that."""
    parser = argparse.ArgumentParser(prog="lrstereo", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        sub = subparsers.add_parser(name, help=help_text, description=help_text)
        if name in commands:
            module = importlib.import_module(f"pipeline.commands.{name}")
            module.add_arguments(sub)
            sub.set_defaults(run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; an error about the user's input prints its message and exits 1."""
    # a path the OS accepts may not be valid UTF-8: print it escaped rather than fail on it
    if hasattr(sys.stdout, "reconfigure"):  # not where a caller replaced stdout
        sys.stdout.reconfigure(errors="backslashreplace")
    argv = sys.argv[1:] if argv is None else argv
    # the top-level parser has no options but --help: the first word is the command
    command = next((arg for arg in argv if not arg.startswith("-")), None)
    args = build_parser(commands={command} & COMMANDS.keys()).parse_args(argv)
    return exit_code_of(lambda: args.run(args), f"lrstereo {args.command}")


if __name__ == "__main__":
    sys.exit(main())
