"""Check: which channels-last Conv2d layers crash oneDNN's backward on this machine.

On torch 2.14.1 (CPU) the weight gradient of a strided 1x1 convolution on a channels-last input
with few channels corrupts the heap and kills the process (bench/README.md section 20). This
script finds where, each case in a fresh process (a crash must not end the scan):

- single layers: Conv2d of kernel 1 and 3, stride 1 and 2, 3 to 24 input and 8 to 32 output
  channels on a (2, C, 64, 64) channels-last input, 3 forward + backward passes; the weight
  gradient is compared with the contiguous layout's;
- the default network's feature extractor (width 8) trained channels-last on (2, 3, 128, 256)
  images for 3 steps, with its layer2 shortcut as the project builds it
  (`SubsampledPointwiseConv2d`) and with the strided nn.Conv2d put back, `--tries` times each.

    .venv/bin/python bench/bench_channels_last_crash.py [--tries 3]   # about 3 min on 2 cores

Results: bench/results/channels_last_crash.json (the machine, every case: exit code, the end of
its stderr).
"""

from __future__ import annotations

import argparse
import itertools
import subprocess
import sys

from bench_vs_original import command_line
from common import PROJECT, machine_description, write_report

KERNELS, STRIDES = (1, 3), (1, 2)
IN_CHANNELS, OUT_CHANNELS = (3, 4, 8, 12, 16, 24), (8, 16, 32)

LAYER = """
import torch
torch.manual_seed(0)
conv = torch.nn.Conv2d({cin}, {cout}, {kernel}, stride={stride}, padding={kernel} // 2,
                       bias=False)
x = torch.randn(2, {cin}, 64, 64)
conv(x.clone().requires_grad_()).square().mean().backward()
reference, conv.weight.grad = conv.weight.grad.clone(), None
for _ in range(3):
    conv(x.contiguous(memory_format=torch.channels_last).requires_grad_()).square().mean().backward()
    assert torch.allclose(conv.weight.grad, reference, rtol=1e-4, atol=1e-6)
    conv.weight.grad = None
print("ok")
"""

EXTRACTOR = """
import torch
from torch import nn
from pipeline.models.feature_extraction import FeatureExtraction
torch.manual_seed(0)
features = FeatureExtraction(width=8)
if {strided}:
    features.layer2[0].downsample[0] = nn.Conv2d(8, 16, 1, stride=2, bias=False)
for _ in range(3):
    features(torch.randn(2, 3, 128, 256)).square().mean().backward()
print("ok")
"""


def run(code: str) -> dict:
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=PROJECT, check=False, timeout=600)
    return {"returncode": done.returncode, "ok": done.returncode == 0 and
            done.stdout.strip().endswith("ok"), "stderr_tail": done.stderr[-300:]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tries", type=int, default=3)
    args = parser.parse_args()

    layers = []
    for kernel, stride, cin, cout in itertools.product(KERNELS, STRIDES, IN_CHANNELS, OUT_CHANNELS):
        result = {"kernel": kernel, "stride": stride, "in_channels": cin, "out_channels": cout,
                  **run(LAYER.format(kernel=kernel, stride=stride, cin=cin, cout=cout))}
        layers.append(result)
        if not result["ok"]:
            print(f"failed: kernel {kernel}, stride {stride}, {cin} -> {cout} channels "
                  f"(exit {result['returncode']})", flush=True)
    failed = [layer for layer in layers if not layer["ok"]]
    print(f"single layers: {len(failed)} of {len(layers)} failed")

    extractor = {}
    for shortcut, strided in (("SubsampledPointwiseConv2d", False), ("strided nn.Conv2d", True)):
        extractor[shortcut] = [run(EXTRACTOR.format(strided=strided)) for _ in range(args.tries)]
        codes = [result["returncode"] for result in extractor[shortcut]]
        print(f"width-8 extractor with the {shortcut} shortcut: exit codes {codes}")

    write_report(PROJECT / "bench" / "results" / "channels_last_crash.json",
                 {"machine": machine_description(), "command": command_line(),
                  "layers": layers, "extractor": extractor})


if __name__ == "__main__":
    main()
