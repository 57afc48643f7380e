"""Where the original PSMNet code lies for the tests that compare against it, and how close our
network's disparity maps must come to its maps.

The original network code (JiaRenChang/PSMNet, MIT) lies outside the project, in
../shared/anchors/psmnet-official; tests import it from there at run time, never copy it, and
skip (or mark the comparison skipped) without it.

Tolerance 1e-2 px. On the CPU our network runs its features and cost volume channels-last
(pipeline.models.volume_layout), where oneDNN sums in another order than on the original's
layout: the maps differ by up to 2.7e-3 px in eval mode (tests/test_published_weights.py) and
3.8e-3 px after one training-mode forward (tests/test_device_check.py); a one-off float64 run,
where oneDNN takes no part, gave identical maps for the two layouts. The tolerance leaves room
for such summation-order changes, of another CPU, thread count or torch build too, and lies more
than three orders of magnitude below what the other align_corners setting misses by on the
published-weights inputs: up to 43 px, 4.6 px on average.
"""

from pathlib import Path

ORIGINAL_CODE = Path(__file__).resolve().parents[2] / "shared" / "anchors" / "psmnet-official"
ORIGINAL_MAP_TOLERANCE_PX = 1e-2
