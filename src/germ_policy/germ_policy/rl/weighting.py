"""Per-sample weights of a batch mean, shared by both objectives (keyframe weighting)."""
from __future__ import annotations

import torch


def weighted_mean(per_sample: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """Mean over the batch, weighted (normalised by the weights' sum, so the scale stays)."""
    if weights is None:
        return per_sample.mean()
    return (per_sample * weights).sum() / weights.sum()
