"""TokenLearner (Ryoo et al. 2021), as used by RT-1: a feature map -> a few tokens.

Each of the ``num_tokens`` outputs is a learnt spatial attention map (softmax
over the h*w positions) applied to the features, so 8 tokens summarise an
image whatever its resolution.

The pooling itself forgets where things were: permuting the places of the
feature map leaves the tokens unchanged; what they know of the place comes from
the features (borders, receptive fields).  With ``grid`` a learnt code per place
is added to the features first, so each token also carries the place it attended
to.  On the tiny preset (a 4 x 4 map) it did not help (docs/results.md,
eighteenth session), so it is off by default.  It starts at zero: the layer starts as the one without it.  It is applied
scaled up (``position_scale``): at the features' size (~1) a plain zero-started
code had moved by only 0.002 after 400 fine-tuning steps at lr 2e-4, so Adam's
steps on it are made 30x larger this way.
"""
from __future__ import annotations

import torch
from torch import nn


class TokenLearner(nn.Module):
    """[N, C, h, w] -> [N, num_tokens, C]."""

    position_scale = 30.0

    def __init__(self, dim: int, num_tokens: int = 8, hidden: int = 64, grid: tuple[int, int] | None = None):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.attn = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, num_tokens))
        self.grid = tuple(grid) if grid else None
        self.position = nn.Parameter(torch.zeros(self.grid[0] * self.grid[1], dim)) if self.grid else None

    def forward(self, fmap: torch.Tensor) -> torch.Tensor:
        x = fmap.flatten(2).transpose(1, 2)                   # [N, hw, C]
        if self.position is not None:
            if tuple(fmap.shape[2:]) != self.grid:
                raise ValueError(f"TokenLearner was built for a {self.grid} feature map, got {tuple(fmap.shape[2:])}")
            x = x + self.position_scale * self.position
        x = self.norm(x)
        weights = self.attn(x).softmax(dim=1)                  # [N, hw, S], sums to 1 over space
        return torch.einsum("nps,npc->nsc", weights, x)        # [N, S, C]
