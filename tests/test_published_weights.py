"""Published PSMNet weights: our PSMNet, loaded from a checkpoint saved as the original release
saves one, computes what the original network computes.

The original network code (JiaRenChang/PSMNet, MIT) lies outside the project, in
../shared/anchors/psmnet-official; it is imported from there at test time, never copied.
Without that folder these tests are skipped.

One seeded original network (random weights, BatchNorm statistics measured on a random input so
that the output is not a saturated softmax) is saved the way its main.py / finetune.py save:
`torch.save({'epoch', 'state_dict', 'train_loss'}, 'checkpoint.tar')` of an `nn.DataParallel`
model ("module." keys). Both networks then run in eval mode on one 256 x 512 pair; the
comparison with torch <= 0.3.1's interpolation on its left 256 x 256 half. maxdisp 48 instead
of the published 192 keeps the CPU time down (a checkpoint's tensors do not depend on
maxdisp): one pass at 256 x 512 takes ~1.3 s on 2 idle cores, ~7 s with another process busy
on one of them.

Tolerance: tests/original_psmnet.py says why 1e-2 px.
"""

from __future__ import annotations

import functools
import importlib
import sys
import warnings
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from original_psmnet import ORIGINAL_CODE, ORIGINAL_MAP_TOLERANCE_PX
from torch import nn

from pipeline.engine.training_config import ModelConfig
from pipeline.models import PSMNet, load_psmnet_checkpoint
from pipeline.stereo import StereoModel

# The original's package name; generic enough that it must not stay in sys.modules.
ORIGINAL_PACKAGE = "models"

MAXDISP = 48
HEIGHT, WIDTH = 256, 512  # the original's SPP pools with fixed 64-px windows at 1/4: >= 256
HALF_WIDTH = 256  # the torch 0.3 comparison runs on the left half, to save time

pytestmark = pytest.mark.skipif(
    not ORIGINAL_CODE.is_dir(),
    reason=f"the original PSMNet code is not at {ORIGINAL_CODE} (../shared/anchors/"
           "psmnet-official next to the repository)",
)


def _is_original_module(name: str) -> bool:
    return name == ORIGINAL_PACKAGE or name.startswith(ORIGINAL_PACKAGE + ".")


def _original_outputs(checkpoint: Path, left: torch.Tensor, right: torch.Tensor) -> dict:
    """Build, calibrate and save the original network; its eval-mode disparities (B, H, W)
    under today's torch, and of the left halves under torch <= 0.3.1's interpolation
    (align_corners=True)."""
    others = {name: sys.modules.pop(name) for name in list(sys.modules)
              if _is_original_module(name)}
    try:
        with pytest.MonkeyPatch.context() as patch, warnings.catch_warnings():
            # F.upsample is deprecated; the original calls it throughout.
            warnings.simplefilter("ignore", UserWarning)
            patch.syspath_prepend(str(ORIGINAL_CODE))
            # Its .cuda() calls (cost volume, disparity levels) become no-ops on a CPU.
            patch.setattr(torch.Tensor, "cuda", lambda self, *args, **kwargs: self)
            original_psmnet = importlib.import_module(f"{ORIGINAL_PACKAGE}.stackhourglass").PSMNet

            torch.manual_seed(0)
            model = nn.DataParallel(original_psmnet(MAXDISP))  # on a CPU it just calls the module
            # BatchNorm statistics of one train-mode pass (momentum None: plain average), so
            # activations keep the scale of a trained network's.
            for module in model.modules():
                if isinstance(module, nn.modules.batchnorm._BatchNorm):
                    module.momentum = None
            generator = torch.Generator().manual_seed(2)
            calibration = [torch.randn(1, 3, HEIGHT, WIDTH, generator=generator) for _ in "lr"]
            with torch.no_grad():
                model.train()(*calibration)
            torch.save({"epoch": 1, "state_dict": model.state_dict(), "train_loss": 0.0},
                       checkpoint)

            model.eval()
            with torch.no_grad():
                today = model(left, right).squeeze(1)
                # torch <= 0.3.1 interpolated linearly as align_corners=True does now.
                patch.setattr(F, "upsample", functools.partial(F.upsample, align_corners=True))
                old_torch = model(left[..., :HALF_WIDTH], right[..., :HALF_WIDTH]).squeeze(1)
    finally:
        for name in [name for name in sys.modules if _is_original_module(name)]:
            del sys.modules[name]
        sys.modules.update(others)
    return {"today": today, "old_torch": old_torch}


@pytest.fixture(scope="module")
def published(tmp_path_factory):
    """(checkpoint path, left, right, the original's outputs)."""
    checkpoint = tmp_path_factory.mktemp("published") / "pretrained_sceneflow.tar"
    generator = torch.Generator().manual_seed(1)
    left, right = (torch.randn(1, 3, HEIGHT, WIDTH, generator=generator) for _ in "lr")
    return checkpoint, left, right, _original_outputs(checkpoint, left, right)


def _ours(checkpoint: Path, align_corners: bool) -> PSMNet:
    model = PSMNet(maxdisp=MAXDISP, width=32, num_hourglasses=3, align_corners=align_corners,
                   negate_cost=False)
    result = load_psmnet_checkpoint(checkpoint, model, strict=True)
    assert result.missing_keys == [] and result.unexpected_keys == []
    return model.eval()


def _max_difference(a: torch.Tensor, b: torch.Tensor) -> float:
    return (a - b).abs().max().item()


def test_original_checkpoint_reproduces_the_original_under_todays_torch(published):
    # The original's F.upsample calls pass no align_corners: today that means False.
    checkpoint, left, right, original = published
    assert 1.0 < original["today"].std().item()  # a spread of disparities, not one value
    with torch.no_grad():
        disparity = _ours(checkpoint, align_corners=False)(left, right)
    assert disparity.shape == original["today"].shape == (1, HEIGHT, WIDTH)
    assert _max_difference(disparity, original["today"]) <= ORIGINAL_MAP_TOLERANCE_PX


def test_align_corners_true_reproduces_the_original_as_torch_0_3_ran_it(published):
    # How the published weights were trained (the author: align_corners=True, PSMNet issue
    # #61 and README).
    checkpoint, left, right, original = published
    with torch.no_grad():
        disparity = _ours(checkpoint, align_corners=True)(left[..., :HALF_WIDTH],
                                                          right[..., :HALF_WIDTH])
    assert disparity.shape == original["old_torch"].shape == (1, HEIGHT, HALF_WIDTH)
    assert _max_difference(disparity, original["old_torch"]) <= ORIGINAL_MAP_TOLERANCE_PX


def test_the_python_api_loads_the_original_tar_with_its_settings(published):
    # what `lrstereo predict --checkpoint X.tar --maxdisp ... --no-align-corners` and
    # pipeline.stereo.StereoModel.load run on; width, hourglasses, variant: the original's
    checkpoint, left, right, original = published
    model = StereoModel.load(checkpoint, device="cpu", precision="fp32", maxdisp=MAXDISP,
                             align_corners=False)
    assert model.config == ModelConfig(maxdisp=MAXDISP, width=32, num_hourglasses=3,
                                       variant="stackhourglass", align_corners=False,
                                       negate_cost=False)
    with torch.no_grad():
        disparity = model.network(left, right)
    assert _max_difference(disparity, original["today"]) <= ORIGINAL_MAP_TOLERANCE_PX
