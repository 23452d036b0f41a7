"""Greedy decoding of one action in NumPy: the policy's per-decision hot path on CPU.

Why a second implementation of the decoder's forward: a decision decodes the 12 action
dims one token at a time, and a one-token layer is ~25 tiny operations on vectors of 128
values.  Each costs little arithmetic, so what a layer costs is the per-operation overhead:
~4-10 us for a torch op on CPU (dispatch, autograd bookkeeping, nn.Module calls) against
~1-2 us for a NumPy one.  Measured on ``checkpoints/germ_tiny``, one CPU thread: the 12-dim
decode 36.7 -> 14.0 ms, a whole decision (with the new frame's encoding) ~1.5x faster
(``python benchmarks/latency.py`` prints both paths).  It is the same float32
arithmetic in the same model (``GermModel.greedy_decode`` stays the reference; tests check
that both pick the same bins and that the logits agree to 1e-4).

Scope: batch 1, greedy (or some dims drawn, ``sample_bin``), the model's weights as they are
when the decoder is built (the policy's model is frozen for inference).  Models with the place token or the ordinal action
code use the torch path (``NumpyGreedyDecoder.unsupported``).
"""
from __future__ import annotations

import math
import threading

import numpy as np
from scipy.special import erf  # exact GELU, as torch's F.gelu (not the tanh approximation)
from threadpoolctl import ThreadpoolController

_INV_SQRT2 = np.float32(1.0 / math.sqrt(2.0))


def sample_bin(logits: np.ndarray, valid: np.ndarray, temperature: float, q_head: bool,
               rng: np.random.Generator) -> int:
    """One bin drawn from a dim's logits [K] instead of their argmax.

    Q-head: P(bin) proportional to Q^(1/T), Q = sigmoid(logit).  Why: the conservative term
    makes a bin's Q grow with how often the data took it there, so the argmax is the densest
    single bin, and an action the data spreads over many neighbouring bins (a turn towards a
    target, a sidestep) loses to one it always takes on one bin (the search turn, standing),
    whatever their summed weight.  A draw weighs the whole spread; T < 1 keeps the bins the
    data never took (Q near 0) out.  Imitation: softmax(logit / T).  Invalid bins never.
    Measured no help on the checkpoint (docs/results.md, fifty-fourth session): level with the
    later dims fed the argmax, 20 points worse when they are conditioned on the draw."""
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    x = np.asarray(logits, dtype=np.float64)
    if q_head:
        score = -np.logaddexp(0.0, -x) / temperature       # log sigmoid(x) / T
    else:
        score = x / temperature
    score = np.where(valid, score, -np.inf)
    p = np.exp(score - score.max())
    return int(rng.choice(len(p), p=p / p.sum()))


def _f32(t) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().float().numpy())


def _layer_norm(x: np.ndarray, w: np.ndarray, b: np.ndarray, eps: float) -> np.ndarray:
    """LayerNorm of one vector (``x.mean()`` would cost ~13 us, a sum and a dot ~4)."""
    xc = x - x.sum() / x.shape[0]
    return xc * (w / math.sqrt(float(np.dot(xc, xc)) / x.shape[0] + eps)) + b


def _gelu(x: np.ndarray) -> np.ndarray:
    return x * (0.5 + 0.5 * erf(x * _INV_SQRT2))


class NumpyDecoderLayer:
    """One decoder block (``modules/transformer.py``) for one token at a time: its weights, laid
    out for ``x @ W``, and its KV cache."""

    def __init__(self, blk, max_len: int):
        from ...modules.moe import SparseMoE
        self.eps1, self.eps2 = blk.ln1.eps, blk.ln2.eps
        self.ln1 = (_f32(blk.ln1.weight), _f32(blk.ln1.bias))
        self.ln2 = (_f32(blk.ln2.weight), _f32(blk.ln2.bias))
        self.qkv_w, self.qkv_b = _f32(blk.attn.qkv.weight.T), _f32(blk.attn.qkv.bias)
        self.out_w, self.out_b = _f32(blk.attn.out.weight.T), _f32(blk.attn.out.bias)
        self.heads = blk.attn.num_heads
        dim = self.qkv_w.shape[0]
        self.head_dim = dim // self.heads
        self.scale = np.float32(1.0 / math.sqrt(self.head_dim))  # scaled_dot_product_attention's default
        ffn = blk.ffn
        self.moe = isinstance(ffn, SparseMoE)
        if self.moe:
            self.top_k = ffn.top_k
            self.w_gate = _f32(ffn.w_gate)
            self.w1, self.b1, self.w2, self.b2 = (_f32(p) for p in (ffn.w1, ffn.b1, ffn.w2, ffn.b2))
        else:
            self.w1, self.b1 = _f32(ffn.fc1.weight.T), _f32(ffn.fc1.bias)
            self.w2, self.b2 = _f32(ffn.fc2.weight.T), _f32(ffn.fc2.bias)
        # Keys / values [heads, max_len, head_dim], preallocated: a new token writes one row
        # instead of concatenating the whole cache.
        self.k = np.zeros((self.heads, max_len, self.head_dim), np.float32)
        self.v = np.zeros_like(self.k)

    # -- one new token at position n (the hot path) --
    def step(self, x: np.ndarray, n: int) -> np.ndarray:
        H, hd = self.heads, self.head_dim
        a = _layer_norm(x, *self.ln1, self.eps1)
        qkv = (a @ self.qkv_w + self.qkv_b).reshape(3, H, hd)
        self.k[:, n], self.v[:, n] = qkv[1], qkv[2]
        keys, values = self.k[:, : n + 1], self.v[:, : n + 1]
        s = (keys @ qkv[0][:, :, None])[:, :, 0] * self.scale                  # [H, n + 1]
        s = np.exp(s - s.max(axis=1, keepdims=True))
        s /= s.sum(axis=1, keepdims=True)
        y = (s[:, None, :] @ values).reshape(-1)
        x = x + (y @ self.out_w + self.out_b)
        return x + self.ffn(_layer_norm(x, *self.ln2, self.eps2))

    def ffn(self, a: np.ndarray) -> np.ndarray:
        """The block's FFN on one token: sparse MoE (clean top-k gating, as in eval) or dense."""
        if not self.moe:
            return _gelu(a @ self.w1 + self.b1) @ self.w2 + self.b2
        logits = (a @ self.w_gate).tolist()  # 8 floats: Python picks the top k faster than NumPy
        experts = sorted(range(len(logits)), key=lambda i: -logits[i])[: self.top_k]  # stable: ties to the lower
        exps = [math.exp(logits[e] - logits[experts[0]]) for e in experts]
        total = sum(exps)
        y = 0.0
        for e, g in zip(experts, exps):
            y = y + (g / total) * (_gelu(a @ self.w1[e] + self.b1[e]) @ self.w2[e] + self.b2[e])
        return y


class NumpyGreedyDecoder:
    """``GermModel.greedy_decode`` for one observation, in NumPy (see the module docstring)."""

    @staticmethod
    def unsupported(model) -> str | None:
        """Why this model cannot be decoded here, or None when it can."""
        c = model.config
        if c.place_token:
            return "the place token"
        if c.ordinal_action_code:
            return "the ordinal action code"
        return None

    def __init__(self, model):
        reason = self.unsupported(model)
        if reason:
            raise ValueError(f"NumPy decoding does not support {reason}; use GermModel.greedy_decode")
        c = model.config
        self.dims, self.num_bins, self.num_prefix = c.action_dims, c.num_bins, model.num_prefix
        self.layers = [NumpyDecoderLayer(blk, model.num_prefix + c.action_dims) for blk in model.decoder.blocks]
        self.ln_f, self.eps_f = (_f32(model.decoder.ln_f.weight), _f32(model.decoder.ln_f.bias)), model.decoder.ln_f.eps
        self.head_w, self.head_b = _f32(model.head.weight.T), _f32(model.head.bias)
        self.pos = _f32(model.pos_embed)
        self.action_embed = _f32(model.action_embed.weight)
        # Invalid bins can never win the argmax: -inf added to their logits.
        self.valid = model.valid_bins.cpu().numpy()
        self.invalid = np.where(self.valid, 0.0, -np.inf).astype(np.float32)
        self.q_head = c.use_q_learning
        # NumPy's BLAS would spread the paper preset's matrix-vector products over every core
        # for no gain (90 ms per decision's steps on 2 threads, 88 ms on 1, measured): the steps
        # run on one thread, as the policy's torch ops do.  Entering the limit costs ~40 us.
        self._blas = ThreadpoolController()
        self._lock = threading.Lock()  # the KV buffers are the decoder's: one decode at a time

    def decode(self, out: np.ndarray, cache: list[tuple[np.ndarray, np.ndarray]],
               forced: dict[int, int] | None = None, sample: dict[int, float] | None = None,
               rng: np.random.Generator | None = None, feed_argmax: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The decoder's output at the prefix's last token, out [d] (after the final LayerNorm),
        and the prefix's per-layer keys / values [heads, L, head_dim] (``GermModel.decode_prefix``)
        -> (bins [D] int64 in decode order, logits [D, K]).  ``forced`` {decode dim: bin} takes
        those bins instead of the argmax (the later dims are conditioned on them); ``sample``
        {decode dim: temperature} draws those dims' bins with ``rng`` (``sample_bin``); with
        ``feed_argmax`` the later dims are conditioned on the argmax there, not on the draw."""
        if sample and rng is None:
            raise ValueError("sampled dims need a random generator")
        if len(cache) != len(self.layers):
            raise ValueError(f"expected keys / values of {len(self.layers)} layers, got {len(cache)}")
        n = cache[0][0].shape[1]  # the prefix length: images' tokens + the start token
        if n != self.num_prefix + 1:
            raise ValueError(f"expected a prefix of {self.num_prefix + 1} tokens, got {n}")
        with self._lock, self._blas.limit(limits=1, user_api="blas"):
            return self._decode(out, cache, n, forced or {}, sample or {}, rng, feed_argmax)

    def _decode(self, out, cache, n, forced, sample, rng, feed_argmax):
        self.load_prefix(cache)
        bins = np.zeros(self.dims, np.int64)
        logits = np.zeros((self.dims, self.num_bins), np.float32)
        for i in range(self.dims):
            logits[i] = self.logits(out)
            if i in forced:
                bins[i] = forced[i]
            elif i in sample:
                bins[i] = sample_bin(logits[i], self.valid[i], sample[i], self.q_head, rng)
            else:
                bins[i] = int(np.argmax(logits[i] + self.invalid[i]))
            if i == self.dims - 1:
                break
            fed = int(np.argmax(logits[i] + self.invalid[i])) if (i in sample and feed_argmax) else bins[i]
            out = self.feed(i, fed, n)
        return bins, logits

    # -- the steps of a decode, for a caller that picks the bins itself (ensemble.py) --
    def load_prefix(self, cache: list[tuple[np.ndarray, np.ndarray]]) -> None:
        n = cache[0][0].shape[1]
        for layer, (k, v) in zip(self.layers, cache):
            layer.k[:, :n], layer.v[:, :n] = k, v

    def logits(self, out: np.ndarray) -> np.ndarray:
        """The head's logits [K] for the next dim from the decoder's output ``out`` [d]."""
        return out @ self.head_w + self.head_b

    def feed(self, i: int, bin_: int, n: int) -> np.ndarray:
        """Dim i's chosen bin in at position n + i -> the decoder's output there (for dim i + 1)."""
        x = self.action_embed[i * self.num_bins + int(bin_)] + self.pos[n + i]
        for layer in self.layers:
            x = layer.step(x, n + i)
        return _layer_norm(x, *self.ln_f, self.eps_f)
