"""Q-Transformer's offline Q-learning loss (Chebotar et al. 2023), as used by GeRM.

The 12-d action is treated as 12 sequential decisions with 256 bins each.
Q_i(s, a_<i, a_i) = sigmoid(logit) lies in [0, 1] (sparse rewards in [0, 1]).

TD targets, from the EMA target network (no gradient):
  * dim i < D-1:  y_i = max_b  Q'_{i+1}(s_t, a_<=i, b)           (maximise over the next dim)
  * dim D-1:      y_i = r + gamma * (1 - done) * max_b Q'_0(s_{t+1}, b)   (next time step)
  * Monte-Carlo lower bound: y_i <- max(y_i, mc_return)  (sparse reward: the return of the
    data's own continuation is a value the optimal policy can always reach)
  * ``mc_mix`` = lambda > 0 (off by default, not in the paper): first y_i <- (1 - lambda) y_i +
    lambda mc_return.  Why: a one-step target moves a failed episode's 0 back one step per
    target-network update, and at gamma = 0.999 over 50-200-step episodes it had not reached
    their early steps after 1000 updates (Q of the data's bins 0.92 with the policy's own
    failures in the data, 0.90 without; docs/results.md, 34th session).  The mixture gives
    every step of a failure a pull towards 0 at once, at the price of the behaviour policy's
    return leaking into the target (biased low where the data's continuation was worse than
    the best one).

Loss (mean over the batch, summed over dims), ``td_loss="mse"`` (the paper's):
  L = 1/2 (Q_i(s, a_data) - y_i)^2                                   TD error, MSE
    + alpha/2 * mean_{b != a_data} Q_i(s, b)^2                       conservative term:
                                                                     unseen bins -> 0
``td_loss="bce"``: the same two terms as sigmoid cross-entropies,
  L = H(y_i, Q_i(s, a_data)) - H(y_i) + alpha * mean_{b != a_data} -log(1 - Q_i(s, b)).
Per state both have the same minimiser, Q = w_data y / (w_data + alpha' w_unseen), so the
values they learn agree; what differs is the gradient on the logit.  MSE's carries a factor
Q (1 - Q), which is small exactly where a rare action's bin has been pushed near 0 by the
conservative term in similar states, so the few samples that should lift it barely count;
the cross-entropy's, Q - y, does not fade (as imitation's does not: p - 1).

``neighbour_bins=k`` > 0: the bins within k of the data bin count as partly seen.  A bin d
away, with w = 1 - |d| / (k + 1), is regressed to w * y with weight w and left out of the
conservative term (d = 0 is the data bin: target y, weight 1).  Why: a continuous action spreads
over many bins (the stop expert's right turns over 34 bins, none on more than 9 % of them,
while its search turn mostly takes one), so with k = 0 each of them is the data bin of a few
samples and an unseen bin of every similar one, and the conservative term holds them all near 0;
pooled over neighbours they add up.  The tent target keeps the data bin the unique maximum where
the data always takes one bin (a gait, the search turn), so the greedy bin does not wander.

``valid`` [D, K] (optional) marks the bins a dim can take: terminate is a flag that
only uses bins 0 and K-1.  Maxima and the conservative mean run over valid bins only.
Averaged over all 255 other bins, the push on "terminate" at the ~98 % of steps where the
data continues would be 1/255 of alpha, while the few final steps pull it to 1 at full
weight: Q(terminate) then generalises high and the policy stops early.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from .weighting import weighted_mean


def q_learning_targets(target_logits: torch.Tensor, next_first_logits: torch.Tensor, reward: torch.Tensor,
                       done: torch.Tensor, mc_return: torch.Tensor, gamma: float,
                       use_mc_lower_bound: bool = True, valid: torch.Tensor | None = None,
                       mc_mix: float = 0.0) -> torch.Tensor:
    """TD targets [B, D] from the target network.

    target_logits:     [B, D, K] target net on (s_t, dataset bins), teacher-forced
    next_first_logits: [B, K]    target net's dim-0 logits on s_{t+1}
    valid:             [D, K]    bins each dim can take (default: all)
    mc_mix:            lambda of the TD / Monte-Carlo mixture (module docstring; 0 = one-step TD)
    """
    if not 0.0 <= mc_mix <= 1.0:
        raise ValueError(f"mc_mix must be in [0, 1], got {mc_mix}")
    with torch.no_grad():
        q, q0 = torch.sigmoid(target_logits), torch.sigmoid(next_first_logits)
        if valid is not None:   # Q >= 0, so 0 never wins a max over valid bins
            q, q0 = q * valid, q0 * valid[0]
        q_next_dim = q[:, 1:].amax(dim=-1)                                              # [B, D-1]
        q_next_step = q0.amax(dim=-1)                                                   # [B]
        last = reward + gamma * (1.0 - done) * q_next_step                              # [B]
        y = torch.cat([q_next_dim, last[:, None]], dim=1)                               # [B, D]
        if mc_mix > 0:
            y = (1.0 - mc_mix) * y + mc_mix * mc_return[:, None]
        if use_mc_lower_bound:
            y = torch.maximum(y, mc_return[:, None])
        return y


TD_LOSSES = ("mse", "bce")


def q_learning_loss(logits: torch.Tensor, actions: torch.Tensor, targets: torch.Tensor,
                    alpha: float, valid: torch.Tensor | None = None,
                    weights: torch.Tensor | None = None,
                    td_loss: str = "mse", neighbour_bins: int = 0) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """TD loss (MSE or sigmoid cross-entropy) + conservative regulariser.

    logits:  [B, D, K] online net, teacher-forced with the dataset bins
    actions: [B, D]    dataset bins (int64)
    targets: [B, D]    from ``q_learning_targets``
    valid:   [D, K]    bins each dim can take (default: all)
    weights: [B]       per-sample weights of the batch mean (default: equal)
    td_loss: "mse" (the paper's) or "bce" (see the module docstring)
    neighbour_bins: k, the bins within k of the data bin count as partly seen (module docstring)
    Returns (loss, metrics).
    """
    if td_loss not in TD_LOSSES:
        raise ValueError(f"td_loss must be one of {TD_LOSSES}, got {td_loss!r}")
    if neighbour_bins < 0:
        raise ValueError(f"neighbour_bins must be >= 0, got {neighbour_bins}")
    B, D, K = logits.shape
    q = torch.sigmoid(logits)                                                           # [B, D, K]
    q_data = q.gather(-1, actions[..., None]).squeeze(-1)                               # [B, D]
    # The data bin and its neighbours: bins [B, D, 2k+1] and their TD weights.
    offsets = torch.arange(-neighbour_bins, neighbour_bins + 1, device=actions.device)
    near = actions[..., None] + offsets
    near_w = (1.0 - offsets.abs() / (neighbour_bins + 1.0)) * ((near >= 0) & (near < K))
    near = near.clamp(0, K - 1)
    if valid is not None:
        near_w = near_w * valid.to(near_w.dtype)[None].expand(B, D, K).gather(-1, near)
    near_w[..., neighbour_bins] = 1.0                                                   # the data bin itself
    # (a sum, not a plain scatter: the clamped indices at the ends repeat a real neighbour's)
    unseen = torch.zeros_like(q).scatter_add_(-1, near, near_w) == 0
    if valid is not None:
        unseen &= valid.bool()
    n_unseen = unseen.sum(dim=-1).clamp(min=1)                                          # [B, D]
    logit_near = logits.gather(-1, near)                                                # [B, D, 2k+1]
    y = targets[..., None] * near_w                                                     # the tent: y at the data bin
    if td_loss == "mse":
        td_near = 0.5 * (torch.sigmoid(logit_near) - y).pow(2)
        push = 0.5 * q.pow(2)
    else:   # less the target's own entropy, so a perfect fit scores 0 as the MSE does
        td_near = (F.binary_cross_entropy_with_logits(logit_near, y, reduction="none")
                   - F.binary_cross_entropy(y, y, reduction="none"))
        push = F.softplus(logits)                                                       # -log(1 - Q)
    td = weighted_mean((td_near * near_w).sum(dim=(1, 2)), weights)
    conservative = weighted_mean((push * unseen).sum(dim=-1).div(n_unseen).sum(dim=1), weights)
    loss = td + alpha * conservative
    metrics = {
        "td_loss": td.detach(),
        "conservative_loss": conservative.detach(),
        "q_data_mean": q_data.detach().mean(),
        "q_unseen_mean": ((q * unseen).sum() / unseen.sum()).detach(),
        "target_mean": targets.mean(),
    }
    return loss, metrics
