"""Imitation (behaviour cloning) objective of germ_no_rl and rt1: cross-entropy over the 256 bins.

With teacher forcing, the logits of dim i are conditioned on the dataset's
bins of dims < i, so this is the exact autoregressive log-likelihood.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from .weighting import weighted_mean


def imitation_loss(logits: torch.Tensor, actions: torch.Tensor,
                   weights: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """logits [B, D, K], actions [B, D] -> (CE summed over dims, averaged over the batch with
    the per-sample ``weights`` [B] if given; metrics)."""
    B, D, K = logits.shape
    ce = F.cross_entropy(logits.reshape(B * D, K), actions.reshape(B * D), reduction="none").view(B, D)
    loss = weighted_mean(ce.sum(dim=1), weights)
    acc = (logits.argmax(-1) == actions).float().mean()
    return loss, {"ce_loss": loss.detach(), "bin_accuracy": acc.detach()}

