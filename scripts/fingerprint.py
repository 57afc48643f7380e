"""Fingerprints of the portable mode per CPU kind: does this machine give the bits the others do?

    python scripts/fingerprint.py            # this machine's against every committed kind
    python scripts/fingerprint.py --record   # and write (or replace) this kind's file
    python scripts/fingerprint.py --strict   # exit 1 where any other kind differs too
    python scripts/fingerprint.py --lock DIR/dvc.lock   # the pipeline part from a tiny project
                                                        # already reproduced (the tests' own)

A fingerprint is what the portable mode (`runtime.portable: true`) computes here, as hashes:

- pipeline: every output of `dvc repro` on the tiny recipe (recipes/tiny.yaml) in a copy of the
  project (study.tiny_project), at PIPELINE_THREADS threads (as the tests reproduce it, so that
  their tiny project's dvc.lock is a fingerprint too): rendered data, detector weights, mask
  caches, pretrained and finetuned weights, metrics, as dvc.lock records them (its md5s).
- step: one training step of params.yaml's network (its width, hourglasses and maxdisp, its
  crop and batch) on a seeded random batch: the output of every module in the order the
  forward pass runs them, then the gradient flowing out of every module in the order backward
  runs them, then the updated weights. Where two kinds differ, the first entry that differs
  names the op (layer by layer, forward and backward).

Each kind's file is results/fingerprints/<kind>.json, named from the CPU's model, family/model
and widest vector extension, and holds that machine's record. Files are compared only where
they were made from the same code and params (their `code` hash): a fingerprint of other code
says nothing about this one's bits. Exit status 1 where this kind's own committed fingerprint
(of the same code) differs: the mode does not repeat on one kind. Another kind that differs is
named with its first differing op (docs/REPRODUCIBILITY.md says which kinds agree); with
--strict that fails too.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path

import yaml

PROJECT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(PROJECT / "stages"))  # stage_params, as the stages import it
FOLDER = PROJECT / "results" / "fingerprints"
# the tiny pipeline's thread count (tests/test_pipeline_dvc.py's project runs at it too)
PIPELINE_THREADS = "1"
# the stages' outputs dvc.lock records, in pipeline order (the first that differs is named)
STAGE_ORDER = ("synth@pretrain", "synth@finetune", "detector", "masks@pretrain", "masks@finetune",
               "stats", "pretrain", "finetune", "evaluate")


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def tensor_sha(tensor) -> str:
    return sha(tensor.detach().contiguous().cpu().numpy().tobytes())


# --- the step: one training step, module by module ------------------------------------------

def step_fingerprint(params: dict) -> dict:
    """Hashes of one training step of params.yaml's network (see the module's doc)."""
    import torch

    from pipeline.losses import LossConfig, stereo_loss
    from pipeline.models import PSMNet

    model_params, train = params["model"], params["pretrain"]
    maxdisp, (height, width), batch = model_params["maxdisp"], train["crop"], train["batch_size"]
    torch.manual_seed(0)
    model = PSMNet(maxdisp=maxdisp, width=model_params["width"],
                   num_hourglasses=model_params["num_hourglasses"]).train()
    generator = torch.Generator().manual_seed(0)
    left, right = (torch.randn(batch, 3, height, width, generator=generator) for _ in range(2))
    shape = (batch, height, width)
    target = {"disparity": torch.rand(shape, generator=generator) * (maxdisp - 2) + 1,
              "valid": torch.ones(shape, dtype=torch.bool),
              "foreground": torch.rand(shape, generator=generator) < 0.2,
              "focal_baseline": torch.full((batch,), 389.0)}
    forward, backward = [], []

    def record(module, inputs, output, name):
        forward.append([name, tensor_sha(output)])
        if output.requires_grad:  # the gradient reaching this output, when backward gets there
            output.register_hook(lambda grad: backward.append([name, tensor_sha(grad)]))

    for name, module in model.named_modules():
        if next(module.children(), None) is None:  # leaves only: each op once
            module.register_forward_hook(
                lambda module, inputs, output, name=name: record(module, inputs, output, name))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    loss_config = LossConfig(variant=params["loss"]["variant"], maxdisp=maxdisp)
    loss, _ = stereo_loss(model(left, right), target, loss_config)
    forward.append(["loss", tensor_sha(loss)])
    loss.backward()
    optimizer.step()
    weights = [[name, tensor_sha(parameter)] for name, parameter in model.named_parameters()]
    return {"forward": forward, "backward": backward, "weights": weights}


# --- the pipeline: the tiny recipe's dvc repro ---------------------------------------------

def tiny_pipeline_lock() -> dict:
    """dvc.lock's stages after `dvc repro` of the tiny recipe in a fresh copy of the project."""
    from study.tiny_project import make_tiny_project, project_environment, run

    env = project_environment(OMP_NUM_THREADS=PIPELINE_THREADS)
    with tempfile.TemporaryDirectory(prefix="lrstereo-fingerprint-") as folder:
        root = make_tiny_project(Path(folder) / "tiny", env)
        print("fingerprint: dvc repro of the tiny recipe (about a minute)", flush=True)
        run(["dvc", "repro"], root, env)
        return yaml.safe_load((root / "dvc.lock").read_text())["stages"]


def pipeline_fingerprint(lock: dict) -> tuple[dict, str]:
    """(output path -> md5 of each stage's outputs, in STAGE_ORDER; the code hash: the md5 of
    every dep and param dvc.lock records) of a tiny project's dvc.lock stages."""
    outputs, code = {}, hashlib.sha256()
    for stage in STAGE_ORDER:
        entry = lock[stage]
        for out in entry.get("outs", []):
            outputs[f"{stage}: {out['path']}"] = out["md5"]
        code.update(json.dumps([entry.get("deps"), entry.get("params")], sort_keys=True).encode())
    return outputs, code.hexdigest()[:16]


# --- kinds and comparison --------------------------------------------------------------------

def first_difference(mine: list, theirs: list) -> str | None:
    """The first [name, hash] entry where two ordered lists differ, as text; None if equal."""
    for index, (a, b) in enumerate(zip(mine, theirs)):
        if a != b:
            return f"entry {index}: {a[0]}" + ("" if a[0] == b[0] else f" (theirs: {b[0]})")
    if len(mine) != len(theirs):
        return f"entry {min(len(mine), len(theirs))}: one list is longer"
    return None


def compare(mine: dict, theirs: dict) -> list[str]:
    """What differs between two fingerprints, one line per part; [] where they are equal."""
    differences = []
    outputs = [[path, md5] for path, md5 in mine["pipeline"].items()]
    recorded = [[path, md5] for path, md5 in theirs["pipeline"].items()]
    differing = [path for (path, md5), (_, other) in zip(outputs, recorded) if md5 != other]
    if differing or len(outputs) != len(recorded):
        differences.append(f"pipeline: {len(differing)} of {len(outputs)} outputs differ, "
                           f"first {differing[0] if differing else '(their count)'}")
    for part in ("forward", "backward", "weights"):
        where = first_difference(mine["step"][part], theirs["step"][part])
        if where:
            differences.append(f"step {part}: first difference at {where}")
    return differences


def this_machine(lock_path: Path | None = None) -> dict:
    """This machine's fingerprint, computed in the portable mode (the pipeline part read from
    `lock_path`, a reproduced tiny project's dvc.lock, where given)."""
    from stage_params import load_params

    from pipeline.machine import kind_name, machine_description

    params = load_params(PROJECT / "params.yaml")
    lock = yaml.safe_load(lock_path.read_text())["stages"] if lock_path else tiny_pipeline_lock()
    outputs, code = pipeline_fingerprint(lock)
    machine = machine_description()
    return {"kind": kind_name(machine), "machine": machine, "code": code,
            "pipeline_threads": PIPELINE_THREADS,
            "command": "python scripts/fingerprint.py --record", "pipeline": outputs,
            "step": step_fingerprint(params)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--record", action="store_true",
                        help=f"write this kind's fingerprint into {FOLDER.relative_to(PROJECT)}/")
    parser.add_argument("--lock", type=Path, default=None,
                        help="a tiny project's dvc.lock, reproduced at PIPELINE_THREADS threads "
                             "in the portable mode, instead of running one")
    parser.add_argument("--strict", action="store_true",
                        help="exit 1 where another kind's fingerprint differs, not only this kind's")
    args = parser.parse_args()
    from pipeline.portable import portable_in_force, restart_with_pins

    if not portable_in_force():
        restart_with_pins("fingerprint")  # the step runs in this process: pinned before torch
    mine = this_machine(args.lock)
    from pipeline.output_files import write_json

    status = 0
    for path in sorted(FOLDER.glob("*.json")):
        theirs = json.loads(path.read_text())
        label = f"{theirs['kind']}{' (this kind)' if theirs['kind'] == mine['kind'] else ''}"
        if theirs["code"] != mine["code"]:
            print(f"{label}: recorded from other code or params (code {theirs['code']}, here "
                  f"{mine['code']}): not comparable; record it again on that kind")
            continue
        differences = compare(mine, theirs)
        print(f"{label}: " + ("the same bits" if not differences else "; ".join(differences)))
        if differences and (theirs["kind"] == mine["kind"] or args.strict):
            status = 1
    if args.record:
        write_json(FOLDER / f"{mine['kind']}.json", mine)
        print(f"wrote {(FOLDER / mine['kind']).relative_to(PROJECT)}.json")
    elif not any(FOLDER.glob(f"{mine['kind']}.json")):
        print(f"{mine['kind']}: no fingerprint committed for this kind yet: run with --record")
    return status


if __name__ == "__main__":
    os.chdir(PROJECT)
    sys.exit(main())
