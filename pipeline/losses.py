"""The paper's training losses (section 3.1): L_disp, L_depth and its fg/bg split.

    L = L_disp + beta * (lam * L_depth_fg + (1 - lam) * L_depth_bg)        variant "disp+fgbg"
    L = L_disp + beta * L_depth                                             variant "disp+depth"
    L = L_depth                                                             variant "depth"
    L = L_disp                                                              variant "disp"

Every term is a smooth-L1 (the paper's, i.e. beta=1 in torch's notation) pooled over all pixels
of the batch (the paper's 1/N sum), not averaged per image. Depth is Z = f * B / d with each
sample's own f * B. A term with no pixel to average over is 0 (with zero gradient), never NaN.

PSMNet returns three disparity maps in training; each map's loss is weighted (0.5, 0.7, 1.0)
and the weighted losses are summed.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from pipeline.geometry import depth_from_disparity

LOSS_VARIANTS = ("disp", "depth", "disp+depth", "disp+fgbg")
# A loss section's keys as a user spells them -> LossConfig's fields (`lambda` is a Python keyword).
LOSS_PARAMS_RENAMES = {"lambda": "lam"}


@dataclass(frozen=True)
class LossConfig:
    """Which loss to train with and its hyper-parameters.

    lam is the paper's lambda (fg weight of the depth loss; `lambda` is a Python keyword).
    Pixels of true depth outside [depth_min, depth_max] (m) are left out of the depth terms, as
    SDN's depth loss does; ground truth outside (0, maxdisp) px is left out of every term.
    output_weights apply to the LAST outputs: one output gets weight output_weights[-1].
    """

    variant: str = "disp+fgbg"
    lam: float = 0.6
    beta: float = 1.0
    depth_min: float = 1.0
    depth_max: float = 80.0
    output_weights: tuple[float, ...] = (0.5, 0.7, 1.0)
    maxdisp: float = 192

    def __post_init__(self):
        # a frozen dataclass: store the weights as a tuple even when given a list (from YAML)
        object.__setattr__(self, "output_weights", tuple(float(w) for w in self.output_weights))
        if self.variant not in LOSS_VARIANTS:
            raise ValueError(
                f"loss variant '{self.variant}' is unknown; use one of {LOSS_VARIANTS}"
            )
        if not 0.0 <= self.lam <= 1.0:
            raise ValueError(f"lambda must be in [0, 1], got {self.lam}")
        if self.beta < 0:
            raise ValueError(f"loss beta must be >= 0, got {self.beta}")
        if not 0 < self.depth_min < self.depth_max:
            raise ValueError(
                f"loss depth range needs 0 < depth_min < depth_max, got [{self.depth_min}, "
                f"{self.depth_max}]"
            )
        if not self.output_weights or any(w < 0 for w in self.output_weights):
            raise ValueError(
                f"loss output_weights must be a non-empty list of weights >= 0, "
                f"got {list(self.output_weights)}"
            )
        if self.maxdisp <= 0:
            raise ValueError(f"loss maxdisp must be > 0, got {self.maxdisp}")


def _mean_or_zero(values: torch.Tensor) -> torch.Tensor:
    """Mean of a 1-D tensor; 0 (with zero gradient) when it is empty."""
    return values.sum() / max(values.numel(), 1)


def _masked_mean(values: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """sum(values * weights) / sum(weights); 0 with zero gradient when sum(weights) is 0."""
    return (values * weights).sum() / weights.sum().clamp(min=1.0)


def _single_output_terms(prediction, batch, config: LossConfig) -> dict[str, torch.Tensor]:
    """L_disp, L_depth, L_depth_fg, L_depth_bg of one disparity map (B, H, W)."""
    # float32 at least: under autocast a float16 map would overflow in f * B / d (Z up to 4e5 m)
    prediction = prediction.to(torch.promote_types(prediction.dtype, torch.float32))
    true_disparity = batch["disparity"].to(prediction.dtype)
    disparity_mask = batch["valid"] & (true_disparity > 0) & (true_disparity < config.maxdisp)

    # indexing with the mask keeps pixels without ground truth out of the graph entirely
    disp_error = F.smooth_l1_loss(
        prediction[disparity_mask], true_disparity[disparity_mask], reduction="none", beta=1.0
    )

    # f * B per sample, broadcast over its pixels; passed as the focal with a unit baseline
    focal_baseline = batch["focal_baseline"].to(prediction.dtype).reshape(-1, 1, 1)
    true_depth = depth_from_disparity(true_disparity, focal_baseline, 1.0)
    # predicted disparity is clamped at geometry.MIN_DISPARITY: Z and its gradient stay finite
    predicted_depth = depth_from_disparity(prediction, focal_baseline, 1.0)
    in_depth_range = (true_depth >= config.depth_min) & (true_depth <= config.depth_max)
    depth_mask = disparity_mask & in_depth_range

    depth_error = F.smooth_l1_loss(
        predicted_depth[depth_mask], true_depth[depth_mask], reduction="none", beta=1.0
    )
    foreground = batch["foreground"][depth_mask].to(depth_error.dtype)  # the paper's B
    return {
        "disp": _mean_or_zero(disp_error),
        "depth": _mean_or_zero(depth_error),
        "depth_fg": _masked_mean(depth_error, foreground),
        "depth_bg": _masked_mean(depth_error, 1.0 - foreground),
    }


def _combine(terms: dict[str, torch.Tensor], config: LossConfig) -> torch.Tensor:
    """The variant's total loss of one output from its terms."""
    if config.variant == "disp":
        return terms["disp"]
    if config.variant == "depth":
        return terms["depth"]
    if config.variant == "disp+depth":
        return terms["disp"] + config.beta * terms["depth"]
    split_depth = config.lam * terms["depth_fg"] + (1.0 - config.lam) * terms["depth_bg"]
    return terms["disp"] + config.beta * split_depth


def stereo_loss(outputs, batch: dict, config: LossConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """The training loss of one batch and its parts for logging.

    outputs: a disparity map (B, H, W) or a tuple of them (PSMNet's training mode, coarse to
    fine). batch: "disparity" (B, H, W), "valid" (B, H, W) bool, "foreground" (B, H, W) bool,
    "focal_baseline" (B,). Returns the total loss (a scalar tensor) and a dict of floats for
    logging: the output-weighted sum of every term, "disp", "depth" (unsplit mean), "depth_fg",
    "depth_bg", whether or not the variant trains with it, and "total".
    """
    if isinstance(outputs, torch.Tensor):
        outputs = (outputs,)
    outputs = tuple(outputs)
    if len(outputs) > len(config.output_weights):
        raise ValueError(
            f"the model returned {len(outputs)} disparity maps but loss output_weights has only "
            f"{len(config.output_weights)} weights: give one weight per output"
        )
    weights = config.output_weights[-len(outputs):]  # the last weight belongs to the final map

    total = None
    weighted_terms = {}
    for weight, prediction in zip(weights, outputs):
        if prediction.shape != batch["disparity"].shape:
            raise ValueError(
                f"predicted disparity has shape {tuple(prediction.shape)} but the ground truth "
                f"has {tuple(batch['disparity'].shape)}: crop or upsample the prediction first"
            )
        terms = _single_output_terms(prediction, batch, config)
        weighted = weight * _combine(terms, config)
        total = weighted if total is None else total + weighted
        for name, value in terms.items():
            weighted_terms[name] = weighted_terms.get(name, 0.0) + weight * value.detach()
    weighted_terms["total"] = total.detach()
    # one device-to-host copy for all parts, not one synchronisation per float
    values = torch.stack(list(weighted_terms.values())).tolist()
    return total, dict(zip(weighted_terms, values))
