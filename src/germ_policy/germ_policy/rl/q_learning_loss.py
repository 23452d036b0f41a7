"""Q-Transformer's offline Q-learning loss (Chebotar et al. 2023), as used by GeRM.

The 12-d action is treated as 12 sequential decisions with 256 bins each.
Q_i(s, a_<i, a_i) = sigmoid(logit) lies in [0, 1] (sparse rewards in [0, 1]).

TD targets, from the EMA target network (no gradient):
  * dim i < D-1:  y_i = max_b  Q'_{i+1}(s_t, a_<=i, b)           (maximise over the next dim)
  * dim D-1:      y_i = r + gamma * (1 - done) * max_b Q'_0(s_{t+1}, b)   (next time step)
  * Monte-Carlo lower bound: y_i <- max(y_i, mc_return)  (sparse reward: the return of the
    data's own continuation is a value the optimal policy can always reach)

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
                       use_mc_lower_bound: bool = True, valid: torch.Tensor | None = None) -> torch.Tensor:
    """TD targets [B, D] from the target network.

    target_logits:     [B, D, K] target net on (s_t, dataset bins), teacher-forced
    next_first_logits: [B, K]    target net's dim-0 logits on s_{t+1}
    valid:             [D, K]    bins each dim can take (default: all)
    """
    with torch.no_grad():
        q, q0 = torch.sigmoid(target_logits), torch.sigmoid(next_first_logits)
        if valid is not None:   # Q >= 0, so 0 never wins a max over valid bins
            q, q0 = q * valid, q0 * valid[0]
        q_next_dim = q[:, 1:].amax(dim=-1)                                              # [B, D-1]
        q_next_step = q0.amax(dim=-1)                                                   # [B]
        last = reward + gamma * (1.0 - done) * q_next_step                              # [B]
        y = torch.cat([q_next_dim, last[:, None]], dim=1)                               # [B, D]
        if use_mc_lower_bound:
            y = torch.maximum(y, mc_return[:, None])
        return y


TD_LOSSES = ("mse", "bce")


def q_learning_loss(logits: torch.Tensor, actions: torch.Tensor, targets: torch.Tensor,
                    alpha: float, valid: torch.Tensor | None = None,
                    weights: torch.Tensor | None = None,
                    td_loss: str = "mse") -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """TD loss (MSE or sigmoid cross-entropy) + conservative regulariser.

    logits:  [B, D, K] online net, teacher-forced with the dataset bins
    actions: [B, D]    dataset bins (int64)
    targets: [B, D]    from ``q_learning_targets``
    valid:   [D, K]    bins each dim can take (default: all)
    weights: [B]       per-sample weights of the batch mean (default: equal)
    td_loss: "mse" (the paper's) or "bce" (see the module docstring)
    Returns (loss, metrics).
    """
    if td_loss not in TD_LOSSES:
        raise ValueError(f"td_loss must be one of {TD_LOSSES}, got {td_loss!r}")
    B, D, K = logits.shape
    q = torch.sigmoid(logits)                                                           # [B, D, K]
    logit_data = logits.gather(-1, actions[..., None]).squeeze(-1)                      # [B, D]
    q_data = torch.sigmoid(logit_data)
    unseen = torch.ones_like(q, dtype=torch.bool).scatter_(-1, actions[..., None], False)
    if valid is not None:
        unseen &= valid.bool()
    n_unseen = unseen.sum(dim=-1).clamp(min=1)                                          # [B, D]
    if td_loss == "mse":
        td_per = 0.5 * (q_data - targets).pow(2)
        push = 0.5 * q.pow(2)
    else:   # less the target's own entropy, so a perfect fit scores 0 as the MSE does
        td_per = (F.binary_cross_entropy_with_logits(logit_data, targets, reduction="none")
                  - F.binary_cross_entropy(targets, targets, reduction="none"))
        push = F.softplus(logits)                                                       # -log(1 - Q)
    td = weighted_mean(td_per.sum(dim=1), weights)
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
