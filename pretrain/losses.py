"""ELoFTR's training losses: focal loss on the coarse and the stage-1 fine assignment,
L2 on the stage-2 sub-pixel offset."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class LossConfig:
    """Weights and focal parameters (ELoFTR: alpha 0.25, gamma 2, sub-pixel weight 0.25)."""

    alpha: float = 0.25  # focal-loss balance
    gamma: float = 2.0  # focal-loss focusing exponent
    coarse_weight: float = 1.0  # weight of the coarse focal loss
    negative_weight: float = 1.0  # weight of the negatives inside the coarse loss
    fine_weight: float = 1.0  # weight of the stage-1 fine focal loss
    subpixel_weight: float = 0.25  # weight of the stage-2 L2 loss


def focal_loss(
    confidence: torch.Tensor,
    positive: torch.Tensor,
    alpha: float,
    gamma: float,
    negative_weight: float = 1.0,
) -> torch.Tensor:
    """Mean focal loss over the positives plus ``negative_weight`` x its mean over the
    negatives (0 weight: positives only), confidence clamped to [1e-6, 1 - 1e-6].
    pos: -alpha (1 - p)^gamma log p; neg: -alpha p^gamma log(1 - p)."""
    p = confidence.clamp(1e-6, 1 - 1e-6)
    loss = confidence.new_zeros(())
    if positive.any():
        pos = p[positive]
        loss = loss + (-alpha * (1 - pos) ** gamma * pos.log()).mean()
    if negative_weight > 0 and (~positive).any():
        neg = p[~positive]
        loss = loss + negative_weight * (-alpha * neg**gamma * (1 - neg).log()).mean()
    return loss


def subpixel_l2(predicted: torch.Tensor, target: torch.Tensor, reach: float = 1.0) -> torch.Tensor:
    """Mean squared distance (px^2) between predicted and target offsets (M, 2), over the
    rows whose target lies within ``reach`` px per axis (what stage 2 can express); 0 when
    none does."""
    keep = torch.isfinite(target).all(1) & (target.abs() <= reach).all(1)
    if not keep.any():
        return predicted.new_zeros(())
    return ((predicted[keep] - target[keep]) ** 2).sum(1).mean()
