"""Per-sample weights of a batch mean, shared by both objectives (keyframe weighting, the
dataset's left-out DAgger labels)."""
from __future__ import annotations

import torch


def weighted_mean(per_sample: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """Mean over the batch, weighted (normalised by the weights' sum, so the scale stays); 0
    for a batch whose weights are all 0 (every sample left out), not NaN."""
    if weights is None:
        return per_sample.mean()
    return (per_sample * weights).sum() / weights.sum().clamp_min(1e-12)
