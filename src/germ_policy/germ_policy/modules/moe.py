"""Sparse mixture-of-experts feed-forward layer (GeRM) and its dense counterpart.

Gating follows Shazeer et al. 2017, as written in the GeRM paper:

    H(x)_i = (x W_g)_i + StandardNormal() * Softplus((x W_noise)_i)   (noise in training only)
    G(x)   = Softmax(KeepTopK(H(x), k))
    y      = sum_{i in TopK} G(x)_i E_i(x)

Dispatch groups the tokens by expert and runs each expert only on the tokens
routed to it (GroupedAddmm: one autograd node for all experts' matmuls), so
compute grows with k, not with the number of experts.  On CPU what costs most
above a dense FFN of the same active width is the expert matmuls themselves:
with ~T*k/E rows each, a row costs ~18% more than in one 256-row GEMM (MKL,
measured), and 4x the weight bytes are read.  benchmarks/moe.py prints that
floor next to the whole layer.

Load balancing (Switch Transformer form, for top-k): with f_i the fraction of
the T*k routing slots that went to expert i and P_i the mean router
probability of expert i,  aux = E * sum_i f_i P_i.  It equals 1 for a
perfectly even router and grows as the router collapses onto few experts;
only P carries gradient, which pulls probability away from overloaded experts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass
class Routing:
    """Which experts each token goes to, and with which weight."""
    experts: torch.Tensor   # int64 [T, k]
    weights: torch.Tensor   # float [T, k], softmax over the k selected logits
    probs: torch.Tensor | None  # float [T, E], softmax over all experts (balancing loss only)


class DenseFFN(nn.Module):
    """The baselines' feed-forward block: Linear -> GELU -> Linear."""

    def __init__(self, dim: int, hidden: int, dropout: float = 0.0):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        aux = x.new_zeros(())  # no balancing loss; made first, as small ops cost more after big matmuls
        y = self.fc2(F.gelu(self.fc1(x)))
        return (self.drop(y) if self.training and self.drop.p > 0 else y), aux


class SparseMoE(nn.Module):
    """``num_experts`` GELU MLPs of width ``hidden``; each token uses its ``top_k`` best."""

    def __init__(self, dim: int, hidden: int, num_experts: int = 8, top_k: int = 2,
                 noisy_gating: bool = True, dropout: float = 0.0):
        super().__init__()
        if not 1 <= top_k <= num_experts:
            raise ValueError(f"top_k must be in [1, {num_experts}], got {top_k}")
        self.dim, self.num_experts, self.top_k, self.noisy_gating = dim, num_experts, top_k, noisy_gating
        self.w_gate = nn.Parameter(torch.zeros(dim, num_experts))
        self.w_noise = nn.Parameter(torch.zeros(dim, num_experts))
        # Experts stored stacked so that one expert is a view, not a module lookup.
        self.w1 = nn.Parameter(torch.empty(num_experts, dim, hidden))
        self.b1 = nn.Parameter(torch.empty(num_experts, hidden))
        self.w2 = nn.Parameter(torch.empty(num_experts, hidden, dim))
        self.b2 = nn.Parameter(torch.empty(num_experts, dim))
        self.drop = nn.Dropout(dropout)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # Same distribution as nn.Linear, per expert.  Gates start at zero: an even router.
        for w, b, fan_in in ((self.w1, self.b1, self.w1.shape[1]), (self.w2, self.b2, self.w2.shape[1])):
            bound = 1.0 / math.sqrt(fan_in)
            nn.init.uniform_(w, -bound, bound)
            nn.init.uniform_(b, -bound, bound)
        nn.init.zeros_(self.w_gate)
        nn.init.zeros_(self.w_noise)

    def route(self, x: torch.Tensor, with_probs: bool = True) -> Routing:
        """x [T, dim] -> Routing (noisy top-k in training, clean top-k in eval)."""
        logits = torch.mm(x, self.w_gate)  # x is [T, dim]; mm skips matmul's shape dispatch (~5 us a call)
        if self.noisy_gating and self.training:
            logits = logits + torch.randn_like(logits) * F.softplus(x @ self.w_noise)
        top_logits, experts = logits.topk(self.top_k, dim=-1)
        probs = logits.softmax(dim=-1) if with_probs else None
        return Routing(experts, top_logits.softmax(dim=-1), probs)

    def balancing_loss(self, r: Routing) -> torch.Tensor:
        counts = torch.bincount(r.experts.flatten(), minlength=self.num_experts).to(r.probs.dtype)
        frac_routed = counts / counts.sum()              # f_i, no gradient
        mean_prob = r.probs.mean(dim=0)                  # P_i
        return self.num_experts * (frac_routed * mean_prob).sum()

    def expert(self, e: int, x: torch.Tensor) -> torch.Tensor:
        """Expert ``e`` on tokens x [n, dim]."""
        h = F.gelu(torch.addmm(self.b1[e], x, self.w1[e]))
        return torch.addmm(self.b2[e], h, self.w2[e])

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x [..., dim] -> (y [..., dim], balancing loss scalar; 0 when not training)."""
        shape = x.shape
        if x.dim() == 0 or shape[-1] != self.dim:
            raise ValueError(f"SparseMoE expects {self.dim} features in the last dimension, got shape {tuple(shape)}")
        if x.dim() != 2:
            x = x.reshape(-1, shape[-1])
        need_aux = self.training and torch.is_grad_enabled()
        r = self.route(x, with_probs=need_aux)
        aux = self.balancing_loss(r) if need_aux else x.new_zeros(())  # small ops before the big matmuls
        if x.shape[0] <= self.few_tokens and not torch.is_grad_enabled():
            y = self._dispatch_per_token(x, r)
        else:
            y = self._dispatch_grouped(x, r)
        if self.training and self.drop.p > 0:  # identity otherwise: skip the call
            y = self.drop(y)
        return y.reshape(shape), aux

    # A few tokens without autograd (greedy decoding): no sort / gather bookkeeping; the gate
    # weights become Python floats that scale the second matmul (addmm's alpha / beta).
    few_tokens = 4
    _views_key = None  # what _expert_views last built its views from

    def _expert_views(self) -> list[tuple[torch.Tensor, ...]]:
        """(w1, b1, w2, b2) of each expert as views, kept between calls: at one token the
        eight indexing ops that would make them cost ~20 us, several per cent of the layer."""
        params = (self.w1, self.b1, self.w2, self.b2)
        key = tuple((p.data_ptr(), p.dtype, p.device) for p in params)  # new after .to() / a reassigned .data
        if self._views_key != key:
            with torch.no_grad():
                self._views = list(zip(*(p.unbind(0) for p in params)))
            self._views_key = key
        return self._views

    def __getstate__(self):  # copies (the EMA target network) rebuild their own views
        state = super().__getstate__()
        state.pop("_views", None)
        state.pop("_views_key", None)
        return state

    def _dispatch_per_token(self, x: torch.Tensor, r: Routing) -> torch.Tensor:
        views = self._expert_views()
        rows = []
        for t, (es, ws) in enumerate(zip(r.experts.tolist(), r.weights.tolist())):
            xt = x if x.shape[0] == 1 else x[t:t + 1]
            chosen = [views[e] for e in es]
            # The token's k hidden rows side by side: one GELU for all (each GELU call costs
            # ~10 us of fixed overhead on CPU, as much as a small matmul).
            h = F.gelu(torch.cat([torch.addmm(b1, xt, w1) for w1, b1, _, _ in chosen]))
            _, _, w2, b2 = chosen[0]
            y = torch.addmm(b2, h[:1], w2, beta=ws[0], alpha=ws[0])
            for j in range(1, len(es)):  # y += w_j * (b2 + h_j W2), in place
                _, _, w2, b2 = chosen[j]
                if w2.dtype != h.dtype:  # autocast does not cast in-place ops
                    w2 = w2.to(h.dtype)
                y.add_(b2, alpha=ws[j]).addmm_(h[j:j + 1], w2, alpha=ws[j])
            rows.append(y)
        return rows[0] if len(rows) == 1 else torch.cat(rows)

    def _dispatch_grouped(self, x: torch.Tensor, r: Routing) -> torch.Tensor:
        # Sort the T*k (token, expert) slots by expert; each expert then multiplies only its
        # own contiguous block of rows.  One gather in, one GELU, one scatter-add out.  All the
        # small bookkeeping ops come before the big matmuls: right after them (caches full of
        # expert weights) each small op costs several times more (~5% of the layer, measured).
        k, dtype = self.top_k, matmul_dtype(x)
        flat_expert = r.experts.flatten()
        order = flat_expert.argsort(stable=True)    # grouped row s holds slot order[s] = token * k + j
        counts = torch.bincount(flat_expert, minlength=self.num_experts).tolist()
        slot_token = torch.div(order, k, rounding_mode="floor")
        slot_weight = r.weights.flatten().index_select(0, order).unsqueeze(1).to(dtype)  # cheaper than w[order, None]
        xs = x.index_select(0, slot_token).to(dtype)
        out = xs.new_zeros(x.shape)
        h = GroupedAddmm.apply(xs, self.w1, self.b1, counts)
        if torch.is_grad_enabled():
            ys = GroupedAddmm.apply(F.gelu(h), self.w2, self.b2, counts) * slot_weight
        else:
            # Inference: the same arithmetic in place, two big buffers instead of four (less
            # memory traffic, fewer page faults).  F.gelu has no in-place form; aten's gelu_ is
            # the same kernel.  xs is dead after fc1, so fc2 writes into it.
            ys = GroupedAddmm.apply(torch.ops.aten.gelu_(h), self.w2, self.b2, counts, xs).mul_(slot_weight)
        return out.index_add_(0, slot_token, ys)


def matmul_dtype(x: torch.Tensor) -> torch.dtype:
    """The dtype a matmul on x runs in: autocast's when it is on.  The out= and in-place
    matmuls used here are not cast by autocast, so the layer casts their operands itself."""
    device = x.device.type
    return torch.get_autocast_dtype(device) if torch.is_autocast_enabled(device) else x.dtype


class GroupedAddmm(torch.autograd.Function):
    """Rows grouped by expert (``counts[e]`` consecutive rows for expert e) -> b[e] + rows @ w[e].

    One autograd node for all experts: the backward writes each expert's weight gradient
    straight into its slice of one [E, ...] tensor (and zeroes only the idle experts'),
    where per-expert views of w would need a stack (a full copy) or a zero-filled
    full-size gradient per expert."""

    @staticmethod
    def forward(ctx, xs: torch.Tensor, w: torch.Tensor, b: torch.Tensor, counts: list[int],
                out: torch.Tensor | None = None) -> torch.Tensor:
        dtype = matmul_dtype(xs)
        xs, w, b = xs.to(dtype), w.to(dtype), b.to(dtype)  # no-op without autocast
        if out is None:
            out = xs.new_empty(xs.shape[0], w.shape[2])
        for n, xe, we, be, oe in zip(counts, xs.split(counts), w.unbind(0), b.unbind(0), out.split(counts)):
            if n:
                torch.addmm(be, xe, we, out=oe)
        ctx.save_for_backward(xs, w)
        ctx.counts = counts
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        xs, w = ctx.saved_tensors
        counts, grad = ctx.counts, grad.to(xs.dtype)  # autograd casts the results back to the inputs' dtypes
        grad_xs = grad_w = grad_b = None
        rows = list(zip(counts, xs.split(counts), grad.split(counts)))
        if ctx.needs_input_grad[0]:
            grad_xs = torch.empty_like(xs)
            for (n, _, ge), we, gxe in zip(rows, w.unbind(0), grad_xs.split(counts)):
                if n:
                    torch.mm(ge, we.T, out=gxe)
        if ctx.needs_input_grad[1]:
            grad_w = torch.empty_like(w)
            for (n, xe, ge), gwe in zip(rows, grad_w.unbind(0)):
                torch.mm(xe.T, ge, out=gwe) if n else gwe.zero_()
        if ctx.needs_input_grad[2]:
            grad_b = grad.new_empty(w.shape[0], w.shape[2])
            for (n, _, ge), gbe in zip(rows, grad_b.unbind(0)):
                torch.sum(ge, 0, out=gbe) if n else gbe.zero_()
        return grad_xs, grad_w, grad_b, None, None
