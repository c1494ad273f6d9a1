"""The S2L-Net loss: MSE against the target range image plus per-column cross-entropy, equal
weights (the paper's eq. 2).

Notation: logits z and softmax p = softmax(z) over the K classes of each column, shape
(B, A, K) with B samples, A = AZIMUTH_COUNT columns, K = 500 range classes (+ 1 no-return class
when the model has one). The target range image t has the same shape:
- a column with a return at class c: one-hot at c, or with label smoothing a Gaussian over the
  neighbouring range classes, exp(-(k - c)^2 / (2 sigma^2)), normalised to sum 1;
- a column with no return within 5 m: all zeros (500 classes), or one-hot at the no-return
  class (501 classes).

Reductions, exactly:
- mse = (1 / (B A)) * sum_b sum_a sum_k (p_bak - t_bak)^2
  (squared error summed over the classes of a column -- a per-column Brier score, so that it
  is on the scale of the cross-entropy -- then averaged over all columns of the batch);
- ce = (1 / N) * sum over the N columns whose target is not all zero of
  -sum_k t_bak log p_bak (averaged over those columns; 0 when there are none). An all-zero
  column takes no cross-entropy: there is no class to aim at; only the MSE term lowers its
  confidence;
- loss = mse + ce.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from s2l_slam.conventions import RANGE_CLASS_COUNT


@dataclass(frozen=True)
class LossConfig:
    smoothing_sigma_bins: float = 1.0
    """Label smoothing: standard deviation, in range classes, of the Gaussian target around the
    true class (0 = one-hot). Near misses then cost less than far ones."""


def target_image(classes: torch.Tensor, class_count: int, sigma_bins: float) -> torch.Tensor:
    """Target range image (B, A, class_count) from true classes (B, A) (-1 = no return)."""
    has_return = classes >= 0
    bins = torch.arange(RANGE_CLASS_COUNT, device=classes.device, dtype=torch.float32)
    if sigma_bins > 0:
        offset = bins - classes.unsqueeze(-1).float()
        ranges = torch.exp(-0.5 * (offset / sigma_bins) ** 2)
        ranges = ranges / ranges.sum(-1, keepdim=True)
    else:
        ranges = (bins == classes.unsqueeze(-1)).float()
    ranges = ranges * has_return.unsqueeze(-1)
    if class_count == RANGE_CLASS_COUNT:
        return ranges
    return torch.cat([ranges, (~has_return).unsqueeze(-1).float()], dim=-1)


def s2l_loss(
    logits: torch.Tensor, classes: torch.Tensor, config: LossConfig = LossConfig()
) -> tuple[torch.Tensor, dict[str, float]]:
    """Loss of logits (B, A, K) against true classes (B, A); returns (loss, {"mse", "ce"})."""
    target = target_image(classes, logits.shape[-1], config.smoothing_sigma_bins)
    log_p = F.log_softmax(logits.float(), dim=-1)
    mse = ((log_p.exp() - target) ** 2).sum(-1).mean()
    has_target = target.sum(-1) > 0
    column_ce = -(target * log_p).sum(-1)
    ce = column_ce[has_target].sum() / has_target.sum().clamp(min=1)
    return mse + ce, {"mse": float(mse.detach()), "ce": float(ce.detach())}
