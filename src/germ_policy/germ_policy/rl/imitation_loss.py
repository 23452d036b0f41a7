"""Imitation (behaviour cloning) objective of germ_no_rl and rt1: cross-entropy over the 256 bins.

With teacher forcing, the logits of dim i are conditioned on the dataset's
bins of dims < i, so this is the exact autoregressive log-likelihood.

``demo_cross_entropy`` is the same term as a regulariser of the Q models (``--bc-weight``).
The TD loss regresses each dataset bin's Q toward a target that is high for the demos of
every state alike, so two look-alike states whose demos act differently (the stop ball
coming from the left or the right) are separated only by small value gaps; the softmax
pits the bins against each other directly.  Only demonstrations are imitated.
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


def demo_cross_entropy(logits: torch.Tensor, actions: torch.Tensor, is_demo: torch.Tensor,
                       valid: torch.Tensor | None = None,
                       weights: torch.Tensor | None = None) -> torch.Tensor:
    """Cross-entropy of the dataset bins over the Q-logits [B, D, K], summed over dims and
    averaged over the batch's demonstrations (``is_demo`` [B]; times ``weights`` if given).
    Bins a dim cannot take (``valid`` [D, K] False) are left out of the softmax.  A batch
    without demonstrations gives 0 (with a graph, so DDP ranks stay in step)."""
    B, D, K = logits.shape
    w = is_demo.to(logits.dtype)
    if weights is not None:
        w = w * weights
    if not bool(w.sum() > 0):
        return 0.0 * logits.sum()
    if valid is not None:
        logits = logits.masked_fill(~valid.bool(), float("-inf"))
    ce = F.cross_entropy(logits.reshape(B * D, K), actions.reshape(B * D), reduction="none").view(B, D).sum(dim=1)
    return (ce * w).sum() / w.sum()
