"""GeRM: FiLM-EfficientNet + TokenLearner -> decoder-only (MoE) transformer -> 12 x 256 bins.

Sequence fed to the decoder (causal attention):

    [ 8 tokens of image 0 | ... | 8 tokens of image 5 | START | a_0 | a_1 | ... | a_10 ]

The output at START scores the 256 bins of dim 0; the output at the token of
the chosen bin a_{i-1} scores dim i.  So dim i sees the images and the chosen
bins of dims < i (and nothing later): the Q-Transformer factorisation
Q(s, a_0..a_{i-1}, a_i).  In training the dataset's bins are fed (teacher
forcing); greedy decoding picks argmax per dim and feeds it back, reusing a
KV cache so that each dim costs one token.

"dim i" is the i-th dim in decode order (``config.action_order``; the presets decode
terminate first).  The model works in decode order throughout; the trainer and
``GermPolicy`` convert at the boundary (``to_decode_order`` / ``to_command_order``).

For Q models the 256 outputs are logits of Q in [0, 1] (Q = sigmoid(logit));
for imitation models they are logits of a categorical distribution.  Both
decode greedily by argmax.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
from collections import OrderedDict
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch import nn

from low_level_ctrl import command_space

from ... import action_tokenizer
from ...modules.film_efficientnet import FiLMEfficientNet
from ...modules.token_learner import TokenLearner
from ...modules.transformer import Decoder
from .configuration_germ import NUM_PLACES, GermConfig

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"


class FrozenFeatureCache:
    """LRU cache of the frozen encoder prefix's output, keyed by a hash of the frame bytes."""

    def __init__(self, max_items: int):
        self.max_items = max_items
        self._store: OrderedDict[bytes, torch.Tensor] = OrderedDict()
        self.hits = self.misses = 0

    @staticmethod
    def key(frame: torch.Tensor) -> bytes:
        return hashlib.blake2b(frame.contiguous().numpy().tobytes(), digest_size=16).digest()

    def __len__(self) -> int:
        return len(self._store)

    def fill(self, frames: torch.Tensor, compute, chunk: int = 64) -> int:
        """Compute and store the frames not cached yet, ``chunk`` at a time; returns how many.

        Batched, this is ~10-20x faster than ``lookup``'s one-by-one path.  Callers pass a
        fixed sequence (e.g. one episode's frames), so a frame always shares its chunk with
        the same frames and a resumed run recomputes bit-identical features."""
        keys = [self.key(f) for f in frames.cpu()]
        first = {k: i for i, k in reversed(list(enumerate(keys)))}
        todo = [k for k in first if k not in self._store]
        for a in range(0, len(todo), chunk):
            ks = todo[a:a + chunk]
            feats = compute(frames[[first[k] for k in ks]])
            for k, f in zip(ks, feats):
                self._store[k] = f.to(torch.float16)
        while len(self._store) > self.max_items:
            self._store.popitem(last=False)
        return len(todo)

    def save(self, path: str | Path, tag: str) -> None:
        """Write the cache to a safetensors file (atomically), so that other training runs
        on the same bags skip the encoding.  ``tag`` names the encoder that made it."""
        if not self._store:
            return
        keys = torch.tensor(np.frombuffer(b"".join(self._store), np.uint8).reshape(len(self._store), -1))
        feats = torch.stack([f.cpu() for f in self._store.values()])
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)  # a fresh checkout has no runs/ yet
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        save_file({"keys": keys, "features": feats}, str(tmp), metadata={"encoder": tag})
        os.replace(tmp, path)

    def load(self, path: str | Path, tag: str) -> int:
        """Add the entries of a file written by ``save`` for the same encoder; returns how many."""
        from safetensors import safe_open
        with safe_open(str(path), "pt") as f:
            found = (f.metadata() or {}).get("encoder")
            if found != tag:
                raise ValueError(f"{path}: frozen features of encoder {found!r}, this model needs {tag!r}")
        d = load_file(str(path))
        keys, feats = d["keys"].numpy(), d["features"]
        if feats.dtype != torch.float16 or keys.ndim != 2 or len(keys) != len(feats):
            raise ValueError(f"{path}: not a frozen-feature cache")
        for k, f in zip(keys, feats):
            self._store[k.tobytes()] = f
        return len(keys)

    def lookup(self, frames: torch.Tensor, compute) -> torch.Tensor:
        """Features for uint8 frames [N, H, W, 3]; ``compute`` runs on the frames not cached."""
        keys = [self.key(f) for f in frames.cpu()]
        todo = list(dict.fromkeys(k for k in keys if k not in self._store))
        if todo:
            first = {k: i for i, k in reversed(list(enumerate(keys)))}
            # One frame at a time: a frame's features then never depend on its batch-mates
            # (batched convolutions round differently), which keeps resumed runs exact.
            new = [compute(frames[first[k]][None])[0] for k in todo]
            for k, feat in zip(todo, new):
                self._store[k] = feat.to(torch.float16)  # half the memory; features are O(1)
                while len(self._store) > self.max_items:
                    self._store.popitem(last=False)
        self.hits += len(keys) - len(todo)
        self.misses += len(todo)
        out = []
        for k in keys:
            self._store.move_to_end(k)
            out.append(self._store[k])
        return torch.stack(out).to(device=frames.device, dtype=torch.float32)


EGO_HIDDEN = 64
EGO_SCALE = (2.0, 2.0, 1.0)   # m, m, rad -> O(1): a second's walk spans ~0.5 m and ~1 rad


def relative_poses(poses: torch.Tensor) -> torch.Tensor:
    """Poses [..., F, 3] (x, y, yaw in the odometry frame) -> each frame's pose seen from the
    last one [..., F, 3]: its position in the last frame's body axes and its yaw offset
    (wrapped to [-pi, pi)), scaled by ``EGO_SCALE``.  The last frame's is zero."""
    now = poses[..., -1:, :]
    dx, dy = poses[..., 0] - now[..., 0], poses[..., 1] - now[..., 1]
    c, s = torch.cos(now[..., 2]), torch.sin(now[..., 2])
    dyaw = torch.remainder(poses[..., 2] - now[..., 2] + torch.pi, 2 * torch.pi) - torch.pi
    rel = torch.stack([c * dx + s * dy, -s * dx + c * dy, dyaw], dim=-1)
    return rel * torch.tensor(EGO_SCALE, dtype=rel.dtype, device=rel.device)


ORDINAL_FREQS = 16   # sin / cos of pi * k * v, k = 1..16: the finest spans 1/8 of a dim's range


def ordinal_features(bins: torch.Tensor, num_bins: int) -> torch.Tensor:
    """Bins [...] -> smooth features [..., 2 * ORDINAL_FREQS + 1] of their value v in [0, 1]."""
    v = bins.to(torch.float32)[..., None] / (num_bins - 1)
    k = torch.arange(1, ORDINAL_FREQS + 1, device=bins.device, dtype=torch.float32)
    return torch.cat([v, torch.sin(torch.pi * k * v), torch.cos(torch.pi * k * v)], dim=-1)


@contextmanager
def onednn_disabled():
    """Run the block with oneDNN (mkldnn) off, then restore the previous setting.

    Why: decoding pushes one token at a time, and for a small contiguous fp32 tensor aten's GELU
    goes through a oneDNN eltwise primitive: 8.7 us for 256 values on one CPU thread against
    1.6 us for aten's own kernel (the same exact-erf GELU, equal to float rounding), ~2 ms of a
    tiny decision's ~33.  The decoder has no convolution that oneDNN would speed up (the encoder
    does: it is ~10x slower without).  The setting is process-wide: a convolution run by another
    thread meanwhile would take aten's kernels too (slower, not wrong)."""
    previous = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = False
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = previous


def _decoding(fn):
    """Decorator: no gradients, oneDNN off (``onednn_disabled``)."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with torch.no_grad(), onednn_disabled():
            return fn(*args, **kwargs)
    return wrapper


class GermModel(nn.Module):
    def __init__(self, config: GermConfig):
        super().__init__()
        self.config = c = config
        self.encoder = FiLMEfficientNet(c.backbone, c.image_size, c.text_dim, c.d_model,
                                        pretrained=c.pretrained_backbone, frozen_blocks=c.frozen_blocks,
                                        freeze_bn=c.freeze_bn, output_stride=c.output_stride)
        self.encoder.net._global_params = self.encoder.net._global_params._replace(
            drop_connect_rate=c.drop_connect_rate)
        grid = self.encoder.feature_grid(c.text_dim) if c.spatial_position else None
        self.token_learner = TokenLearner(c.d_model, c.tokens_per_image, c.token_learner_hidden, grid)
        self.start_token = nn.Parameter(torch.zeros(c.d_model))
        # Input embedding of "dim i took bin b" for dims 0..D-2 (the last dim is never an input).
        self.action_embed = nn.Embedding((c.action_dims - 1) * c.num_bins, c.d_model)
        # Each bin's embedding above is its own vector: bins b and b + 1 of vx mean nothing alike
        # until each has been seen often (cosine 0.2 in the tiny checkpoint), and a bin the greedy
        # chain picks but the data rarely took conditions the later dims on noise.  The optional
        # ordinal code adds, per dim, a learnt map of sin / cos features of the bin's value,
        # shared by all bins; zero at the start, so a fine-tune begins at the checkpoint's policy.
        self.action_code = (nn.Parameter(torch.zeros(c.action_dims - 1, 2 * ORDINAL_FREQS + 1, c.d_model))
                            if c.ordinal_action_code else None)
        # Place token: the target's place (data/grounding_labels.py) read from each frame's tokens
        # and fed back into them.  Its embedding starts at zero (place_embed_std = 0), so a
        # fine-tune begins at the checkpoint's policy; trained so, it stays ~200x smaller than the
        # tokens (docs/results.md, twenty-ninth session), hence the option of a larger start.
        self.place_head = nn.Linear(c.tokens_per_image * c.d_model, NUM_PLACES) if c.place_token else None
        self.place_embed = nn.Linear(NUM_PLACES, c.d_model) if c.place_token else None
        if self.place_embed is not None:
            if c.place_embed_std > 0:
                nn.init.normal_(self.place_embed.weight, std=c.place_embed_std)
            else:
                nn.init.zeros_(self.place_embed.weight)
            nn.init.zeros_(self.place_embed.bias)
        # Ego-motion: an MLP of each frame's pose relative to the current one, added to that
        # frame's tokens.  Its output layer starts at zero, so a fine-tune begins at the
        # checkpoint's policy.
        self.ego_embed = nn.Sequential(nn.Linear(3, EGO_HIDDEN), nn.GELU(), nn.Linear(EGO_HIDDEN, c.d_model)) \
            if c.ego_motion else None
        if self.ego_embed is not None:
            nn.init.zeros_(self.ego_embed[2].weight)
            nn.init.zeros_(self.ego_embed[2].bias)
        self.num_prefix = c.history * c.tokens_per_image
        self.pos_embed = nn.Parameter(torch.zeros(self.num_prefix + c.action_dims, c.d_model))
        self.decoder = Decoder(c.d_model, c.num_layers, c.num_heads, c.use_moe, c.expert_hidden,
                               c.dense_hidden, c.num_experts, c.top_k, c.noisy_gating, c.dropout)
        self.head = nn.Linear(c.d_model, c.num_bins)
        nn.init.normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.start_token, std=0.02)
        nn.init.normal_(self.action_embed.weight, std=0.02)
        # Bins each dim (in decode order) can take. A plain tensor, not a buffer: it follows from
        # the tokenizer, so checkpoints do not carry it and DDP does not broadcast it.
        valid = torch.as_tensor(action_tokenizer.valid_bins()) if c.action_dims == action_tokenizer.DIM \
            else torch.ones(c.action_dims, c.num_bins, dtype=torch.bool)
        self.valid_bins = valid[list(c.action_order)]
        use_cache = c.cache_frozen_features and c.frozen_blocks > 0
        self.frozen_cache = FrozenFeatureCache(c.frozen_cache_size) if use_cache else None

    # ---- images + instruction -> tokens ----
    def frame_tokens(self, frames: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        """uint8 frames [B, F, H, W, 3] + text embeddings [B, T] -> tokens [B, F, S, d]."""
        if frames.ndim != 5 or frames.dtype != torch.uint8 or frames.shape[-1] != 3:
            raise ValueError(f"frames must be uint8 [B, F, H, W, 3], got {frames.dtype} {tuple(frames.shape)}")
        if text.ndim != 2 or text.shape != (frames.shape[0], self.config.text_dim):
            raise ValueError(f"text must be [B={frames.shape[0]}, {self.config.text_dim}], got {tuple(text.shape)}")
        B, F = frames.shape[:2]
        flat = frames.reshape(B * F, *frames.shape[2:])
        if self.frozen_cache is not None:
            with torch.no_grad():
                feats = self.frozen_cache.lookup(flat, self.encoder.frozen_features)
        else:
            feats = self.encoder.frozen_features(flat)
        if self.training and self.config.feature_dropout > 0:
            feats = nn.functional.dropout2d(feats, self.config.feature_dropout)
        fmap = self.encoder.forward_from_frozen(feats, text.repeat_interleave(F, dim=0))
        return self.token_learner(fmap).view(B, F, self.config.tokens_per_image, self.config.d_model)

    def add_ego_motion(self, tokens: torch.Tensor, poses: torch.Tensor | None) -> torch.Tensor:
        """Tokens [B, F, S, d] of one state's frames + the robot's odometry poses then [B, F, 3]
        (x, y, yaw) -> the tokens with each frame's pose relative to the last frame added
        (``ego_motion`` models; the others return the tokens unchanged)."""
        if self.ego_embed is None:
            return tokens
        if poses is None or poses.shape != tokens.shape[:2] + (3,):
            raise ValueError(f"an ego_motion model needs poses [B, F, 3] with its frames' tokens "
                             f"{tuple(tokens.shape[:2])}, got {None if poses is None else tuple(poses.shape)}")
        return tokens + self.ego_embed(relative_poses(poses.to(tokens.dtype)))[:, :, None, :]

    def frozen_tag(self) -> str:
        """Names the frozen encoder prefix (what a saved frozen-feature cache depends on)."""
        c = self.config
        tag = f"{c.backbone}|pretrained={c.pretrained_backbone}|{c.image_size[0]}x{c.image_size[1]}|frozen={c.frozen_blocks}"
        return tag if c.output_stride == 32 else f"{tag}|os={c.output_stride}"  # old cache files keep their tag

    def place_logits(self, tokens: torch.Tensor) -> torch.Tensor:
        """Tokens [B, F, S, d] -> logits [B, F, NUM_PLACES] of the target's place in each frame
        (``place_token`` models only)."""
        if self.place_head is None:
            raise ValueError("place_logits needs a model with place_token=True")
        return self.place_head(tokens.flatten(2))

    # ---- tokens -> per-dim logits ----
    def _prefix(self, tokens: torch.Tensor) -> torch.Tensor:
        B, F, S, d = tokens.shape
        if F * S != self.num_prefix:
            raise ValueError(f"expected {self.config.history} images x {S} tokens, got {F} images")
        if self.place_head is not None:
            place = torch.softmax(self.place_logits(tokens), dim=-1)
            tokens = tokens + self.place_embed(place)[:, :, None, :]
        start = self.start_token.expand(B, 1, d)
        return torch.cat([tokens.reshape(B, F * S, d), start], dim=1) + self.pos_embed[: F * S + 1]

    def _action_inputs(self, actions: torch.Tensor, dims: range) -> torch.Tensor:
        """Embeddings of the bins of ``dims`` (each < D-1) for actions [B, len(dims)]."""
        # Each dim's bins have their own rows; one decoded dim needs only an int offset (no
        # tensor built from a Python list at every decoded dim).
        offs = dims[0] * self.config.num_bins if len(dims) == 1 else \
            torch.arange(dims[0], dims[-1] + 1, device=actions.device) * self.config.num_bins
        x = self.action_embed(actions + offs) + self.pos_embed[self.num_prefix + 1 + dims[0]:
                                                               self.num_prefix + 1 + dims[-1] + 1]
        if self.action_code is not None:
            x = x + torch.einsum("blf,lfd->bld", ordinal_features(actions, self.config.num_bins),
                                 self.action_code[dims[0]:dims[-1] + 1])
        return x

    def forward(self, tokens: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Teacher-forced logits [B, D, K] for dataset bins actions [B, D]; plus the MoE balancing loss."""
        D, K = self.config.action_dims, self.config.num_bins
        if actions.shape != (tokens.shape[0], D) or actions.dtype != torch.int64:
            raise ValueError(f"actions must be int64 [B, {D}], got {actions.dtype} {tuple(actions.shape)}")
        if actions.min() < 0 or actions.max() >= K:
            raise ValueError(f"action bins must lie in [0, {K})")
        x = torch.cat([self._prefix(tokens), self._action_inputs(actions[:, : D - 1], range(D - 1))], dim=1)
        h, aux, _ = self.decoder(x)
        return self.head(h[:, -D:]), aux

    def first_dim_logits(self, tokens: torch.Tensor) -> torch.Tensor:
        """Logits [B, K] of dim 0 only (no action inputs needed): the next state's max for TD."""
        h, _, _ = self.decoder(self._prefix(tokens))
        return self.head(h[:, -1])

    @_decoding
    def greedy_decode(self, tokens: torch.Tensor, smooth_bins: int = 0, forced: dict[int, int] | None = None,
                      sample: dict[int, float] | None = None, rng: np.random.Generator | None = None,
                      feed_argmax: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Argmax bin per dim, autoregressively with a KV cache -> (bins [B, D], logits [B, D, K]).
        ``smooth_bins`` > 0: each dim takes the best window of 2 * smooth_bins + 1 neighbouring bins
        (its centre), see ``_argmax``.  ``forced`` {decode dim: bin} takes those bins instead of
        the argmax, for every row (the later dims are conditioned on them).  ``sample`` {decode
        dim: temperature} draws those dims' bins with ``rng`` instead (``numpy_decode.sample_bin``);
        with ``feed_argmax`` the later dims are conditioned on the argmax there, not on the draw."""
        D = self.config.action_dims
        forced, sample = forced or {}, sample or {}
        if sample and rng is None:
            raise ValueError("sampled dims need a random generator")
        if sample:   # (numpy_decode loads SciPy: only when asked, as GermPolicy does)
            from .numpy_decode import sample_bin

        def pick(logits_i, i):
            if i in forced:
                return torch.full(logits_i.shape[:1], int(forced[i]), dtype=torch.long, device=logits_i.device)
            if i in sample:
                valid = self.valid_bins[i].cpu().numpy()
                drawn = [sample_bin(row, valid, sample[i], self.config.use_q_learning, rng)
                         for row in logits_i.float().cpu().numpy()]
                return torch.tensor(drawn, dtype=torch.long, device=logits_i.device)
            return self._argmax(logits_i, i, smooth_bins)

        h, _, cache = self.decoder(self._prefix(tokens))
        logits = [self.head(h[:, -1])]
        bins = [pick(logits[-1], 0)]
        for i in range(1, D):
            fed = self._argmax(logits[-1], i - 1) if feed_argmax and i - 1 in sample else bins[-1]
            x = self._action_inputs(fed[:, None], range(i - 1, i))
            h, _, cache = self.decoder(x, cache)
            logits.append(self.head(h[:, -1]))
            bins.append(pick(logits[-1], i))
        return torch.stack(bins, dim=1), torch.stack(logits, dim=1)

    @_decoding
    def decode_prefix(self, tokens: torch.Tensor) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """One observation's prefix through the decoder, for ``NumpyGreedyDecoder``: tokens
        [1, F, S, d] -> (the decoder's output at the start token [d], per layer keys / values
        [heads, L, head_dim])."""
        if tokens.shape[0] != 1:
            raise ValueError(f"decode_prefix takes one observation, got a batch of {tokens.shape[0]}")
        h, _, cache = self.decoder(self._prefix(tokens))
        return h[0, -1].numpy(), [(k[0].numpy(), v[0].numpy()) for k, v in cache]

    @_decoding
    def beam_decode(self, tokens: torch.Tensor, width: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Beam search over the 12 dims -> (bins [B, D], score [B]).

        Greedy decoding commits to each dim's best bin before it sees what the later dims make
        of it.  This keeps the ``width`` best partial actions instead.  A partial action's score
        is, for the Q-head, the Q of its last bin (Q of dim i estimates the best completion's
        value, so partial actions of any length compare), for imitation its summed
        log-probability.  The best complete action wins.  width = 1 is greedy decoding.
        Terminate is not searched: each beam takes its own best terminate bin.  Searched, a
        beam through "terminate" often scores highest (the Q of a finished task is the
        reward), and the robot would stop wherever it is."""
        if width < 1:
            raise ValueError(f"beam width must be >= 1, got {width}")
        D, K = self.config.action_dims, self.config.num_bins
        q_head = self.config.use_q_learning
        h, _, cache = self.decoder(self._prefix(tokens))
        B = h.shape[0]
        seqs = torch.zeros(B, 1, 0, dtype=torch.long, device=h.device)
        score = torch.zeros(B, 1, device=h.device)
        logits = self.head(h[:, -1])[:, None]           # [B, beams, K]
        terminate = self.config.action_order.index(action_tokenizer.TERMINATE) if D == action_tokenizer.DIM else -1
        for i in range(D):
            valid = self.valid_bins[i].to(logits.device)
            step = logits.sigmoid() if q_head else logits.log_softmax(dim=-1)
            cand = (step if q_head else score[..., None] + step).masked_fill(~valid, float("-inf"))
            if i == terminate:                                   # [B, beams, K] -> each beam's best
                score, bins = cand.max(dim=2)
                parent = torch.arange(bins.shape[1], device=h.device).expand_as(bins)
            else:
                n = min(width, int(valid.sum()) * seqs.shape[1])  # no beam ever holds an invalid bin
                score, idx = cand.flatten(1).topk(n, dim=1)       # over [beams * K]
                parent, bins = idx // K, idx % K
            seqs = torch.cat([seqs.gather(1, parent[..., None].expand(-1, -1, seqs.shape[2])), bins[..., None]], 2)
            if i == D - 1:
                break
            rows = (torch.arange(B, device=h.device)[:, None] * logits.shape[1] + parent).flatten()
            cache = [(k[rows], v[rows]) for k, v in cache]                   # each beam's own history
            x = self._action_inputs(bins.reshape(-1, 1), range(i, i + 1))
            h, _, cache = self.decoder(x, cache)
            logits = self.head(h[:, -1]).view(B, bins.shape[1], K)
        best = score.argmax(dim=1)
        return seqs[torch.arange(B), best], score[torch.arange(B), best]

    def _argmax(self, logits: torch.Tensor, dim: int, smooth_bins: int = 0) -> torch.Tensor:
        """Best valid bin of decode dim ``dim`` (terminate: bin 0 or the last one).

        With ``smooth_bins`` = s > 0 the score of a bin is the mean, over it and its s neighbours
        on each side, of Q = sigmoid(logit) (Q-learning) or of the probability (imitation), on
        the idea that a lone high bin among low neighbours is the head's noise.  Measured wrong
        for the Q-head: the conservative term makes the data's bin exactly such a spike, and
        s = 3 halved the checkpoint's success (docs/results.md).  Invalid bins count 0 and are
        never chosen."""
        valid = self.valid_bins[dim].to(logits.device)
        if smooth_bins > 0:
            score = logits.sigmoid() if self.config.use_q_learning else logits.softmax(dim=-1)
            score = F.avg_pool1d(score.masked_fill(~valid, 0.0)[:, None], 2 * smooth_bins + 1, stride=1,
                                 padding=smooth_bins, count_include_pad=True)[:, 0]
            return score.masked_fill(~valid, -1.0).argmax(dim=-1)
        return logits.masked_fill(~valid, float("-inf")).argmax(dim=-1)

    # ---- command order <-> decode order (config.action_order) ----
    def to_decode_order(self, actions: torch.Tensor) -> torch.Tensor:
        """Bins [..., D] in the command's order -> the order the head decodes them."""
        return actions[..., list(self.config.action_order)]

    def to_command_order(self, bins: torch.Tensor) -> torch.Tensor:
        """Bins [..., D] in decode order -> the command's order."""
        out = torch.empty_like(bins)
        out[..., list(self.config.action_order)] = bins
        return out


# ---------------------------------------------------------------- checkpoints
def save_pretrained(model: GermModel, directory: str | Path, extra: dict | None = None) -> Path:
    """Write ``config.json`` + ``model.safetensors`` atomically (temp dir, then rename)."""
    directory = Path(directory)
    tmp = directory.with_name(directory.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    save_file(state, str(tmp / WEIGHTS_NAME))
    meta = {"config": model.config.to_dict(), **(extra or {})}
    (tmp / CONFIG_NAME).write_text(json.dumps(meta, indent=2))
    if directory.exists():
        old = directory.with_name(directory.name + f".old{os.getpid()}")
        os.replace(directory, old)
        os.replace(tmp, directory)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, directory)
    return directory


def load_pretrained(directory: str | Path, map_location: str = "cpu") -> GermModel:
    """Rebuild a GermModel from a directory written by ``save_pretrained``."""
    directory = Path(directory)
    cfg_path, w_path = directory / CONFIG_NAME, directory / WEIGHTS_NAME
    if not cfg_path.is_file() or not w_path.is_file():
        raise FileNotFoundError(f"{directory} is not a GeRM checkpoint (needs {CONFIG_NAME} and {WEIGHTS_NAME})")
    meta = json.loads(cfg_path.read_text())
    config = GermConfig.from_dict(meta["config"])
    # Weights come from the checkpoint: do not load ImageNet weights first.
    config_build = GermConfig.from_dict({**config.to_dict(), "pretrained_backbone": False})
    model = GermModel(config_build)
    model.config = config
    state = load_file(str(w_path), device=map_location)
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise ValueError(f"checkpoint {directory} does not match its config: missing {missing[:5]}, "
                         f"unexpected {unexpected[:5]}")
    return model


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint dir itself, a training checkpoint (``step_N``, its ``model``), or a
    training run dir (its ``latest.json``)."""
    path = Path(path)
    for candidate in (path, path / "model"):
        if (candidate / CONFIG_NAME).is_file():
            return candidate
    latest = path / "latest.json"
    if latest.is_file():
        return path / json.loads(latest.read_text())["checkpoint"] / "model"
    raise FileNotFoundError(f"no GeRM checkpoint at {path}")


# ---------------------------------------------------------------- policy API
# The command fields a sampling policy draws by default: the velocities, where the data spreads one
# decision (turn towards it, step aside) over many bins.  Gait, posture and terminate stay greedy.
SAMPLE_FIELDS = ("vx", "vy", "wz")


class GermPolicy:
    """What the policy node and the evaluator call.

    >>> policy = GermPolicy.load("runs/germ_tiny")
    >>> bins12, vec12 = policy.act(images_uint8_6xHxWx3, "Go to the red cube slowly with a trotting gait.")

    Frame tokens depend only on (frame, instruction), so they are cached: at
    5 Hz with a 6-frame history each tick encodes only the new frame.
    """

    def __init__(self, model: GermModel, text_encoder=None, device: str = "cpu", token_cache_size: int = 64,
                 smooth_bins: int = 0, beam_width: int = 1, numpy_decode: bool = True,
                 sample_temperature: float = 0.0, sample_fields: tuple[str, ...] = SAMPLE_FIELDS,
                 sample_feed_argmax: bool = False, seed: int = 0):
        from ...modules.text_encoder import TextEncoder
        from .numpy_decode import NumpyGreedyDecoder
        if smooth_bins < 0:
            raise ValueError(f"smooth_bins must be >= 0, got {smooth_bins}")
        if beam_width < 1 or (beam_width > 1 and smooth_bins):
            raise ValueError(f"beam_width must be >= 1 and is not combined with smooth_bins, got {beam_width}")
        if not sample_temperature >= 0 or (sample_temperature and (smooth_bins or beam_width > 1)):
            raise ValueError(f"sample_temperature must be >= 0 and is not combined with smoothing or beams, "
                             f"got {sample_temperature}")
        self.smooth_bins = smooth_bins  # GermModel._argmax
        self.beam_width = beam_width    # GermModel.beam_decode (1: greedy)
        # > 0: these command fields are drawn (numpy_decode.sample_bin), the others greedy.
        order = list(model.config.action_order)
        unknown = [f for f in sample_fields if f not in command_space.INDEX]
        if unknown:
            raise ValueError(f"unknown command fields to sample: {unknown} (known: {list(command_space.FIELDS)})")
        self.sample = {order.index(command_space.INDEX[f]): sample_temperature
                       for f in sample_fields} if sample_temperature else {}
        self.sample_feed_argmax = sample_feed_argmax   # the later dims see the argmax, not the draw
        self.rng = np.random.default_rng(seed)
        self.model = model.to(device).eval()
        # The policy only decides: BatchNorm folded into the convolutions (5-6 % less decision
        # time on CPU).  The model is the policy's from here on; it refuses train().
        self.model.encoder.fold_batchnorm()
        # The per-frame token cache below already skips repeated frames; the trainer's
        # frozen-feature cache would only grow without bound in a long-running node.
        self.model.frozen_cache = None
        self.device = device
        # Greedy decoding on CPU runs its one-token steps in NumPy (numpy_decode.py: the same
        # bins, a decision ~1.5x faster); the torch path stays for GPUs, smoothing, beams and
        # the models NumPy does not cover.
        use_numpy = numpy_decode and torch.device(device).type == "cpu" and beam_width == 1 and not smooth_bins \
            and NumpyGreedyDecoder.unsupported(self.model) is None
        self.numpy_decoder = NumpyGreedyDecoder(self.model) if use_numpy else None
        self.text_encoder = text_encoder or TextEncoder()
        self._tokens: OrderedDict[tuple[bytes, str], torch.Tensor] = OrderedDict()
        self._cache_size = token_cache_size

    @classmethod
    def load(cls, checkpoint: str | Path, device: str = "cpu", text_encoder=None, smooth_bins: int = 0,
             beam_width: int = 1, numpy_decode: bool = True, sample_temperature: float = 0.0,
             sample_fields: tuple[str, ...] = SAMPLE_FIELDS, sample_feed_argmax: bool = False) -> "GermPolicy":
        return cls(load_pretrained(resolve_checkpoint(checkpoint)), text_encoder, device, smooth_bins=smooth_bins,
                   beam_width=beam_width, numpy_decode=numpy_decode, sample_temperature=sample_temperature,
                   sample_fields=sample_fields, sample_feed_argmax=sample_feed_argmax)

    def reseed(self, seed: int) -> None:
        """Restart the draws of the sampled dims (an evaluation seeds each episode's)."""
        self.rng = np.random.default_rng(seed)

    @property
    def history(self) -> int:
        return self.model.config.history

    @property
    def history_stride(self) -> int:
        return self.model.config.history_stride

    @property
    def history_offsets(self) -> tuple[int, ...]:
        """Ticks back of each history image, oldest first (policy_runtime.FrameHistory)."""
        return self.model.config.history_offsets

    @property
    def ego_motion(self) -> bool:
        """Does ``act`` need the robot's odometry pose at each history frame?"""
        return self.model.config.ego_motion

    def reset(self) -> None:
        self._tokens.clear()

    @torch.no_grad()
    def warm_up(self) -> None:
        """Load the sentence encoder and run one decode on blank frames, now.  Without it the
        first instruction a node gets on a fresh machine (no cached embeddings) blocks its
        control loop for seconds.  Caches nothing: the first real frames are encoded anew."""
        self.text_encoder.load_model()
        h, w = self.model.config.image_size
        frames = torch.zeros(1, self.history, h, w, 3, dtype=torch.uint8, device=self.device)
        text = torch.zeros(1, self.model.config.text_dim, device=self.device)
        poses = torch.zeros(1, self.history, 3, device=self.device)
        self.model.greedy_decode(self.model.add_ego_motion(self.model.frame_tokens(frames, text), poses))

    @torch.no_grad()
    def act(self, images, instruction: str, poses=None, forced: dict[int, int] | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
        """images uint8 [history, H, W, 3] (oldest first) + instruction -> (bins int64 [12], command [12]).
        An ``ego_motion`` model also takes the robot's odometry pose at each image, [history, 3]
        (x, y, yaw); other models ignore ``poses``.  ``forced`` {command dim: bin} decodes those
        dims as given, the others conditioned on them (``germ eval --expert-dims``: what a
        policy would do if it got one decision right); greedy decoding only."""
        forced_decode = self._forced_decode_dims(forced)
        tokens = self.tokens(images, instruction)
        if self.ego_motion:
            p = None if poses is None else torch.as_tensor(np.asarray(poses), dtype=torch.float32)
            if p is None or p.shape != (self.history, 3) or not torch.isfinite(p).all():
                raise ValueError(f"this policy needs the robot's finite poses [{self.history}, 3] (x, y, yaw) "
                                 f"at its images, got {None if p is None else tuple(p.shape)}")
            tokens = self.model.add_ego_motion(tokens, p[None].to(self.device))
        sample = {i: t for i, t in self.sample.items() if i not in forced_decode}
        if self.numpy_decoder is not None:
            bins = torch.from_numpy(self.numpy_decoder.decode(*self.model.decode_prefix(tokens), forced_decode,
                                                              sample, self.rng, self.sample_feed_argmax)[0])[None]
        elif self.beam_width > 1:
            bins, _ = self.model.beam_decode(tokens, self.beam_width)
        else:
            bins, _ = self.model.greedy_decode(tokens, self.smooth_bins, forced_decode, sample, self.rng,
                                               self.sample_feed_argmax)
        bins = self.model.to_command_order(bins)[0].cpu().numpy().astype(np.int64)
        return bins, action_tokenizer.decode(bins)

    def _forced_decode_dims(self, forced: dict[int, int] | None) -> dict[int, int]:
        """{command dim: bin} -> {decode dim: bin}, checked."""
        if not forced:
            return {}
        if self.beam_width > 1 or self.smooth_bins:
            raise ValueError("forced bins are for greedy decoding (not beam search or smoothed bins)")
        order, K = list(self.model.config.action_order), self.model.config.num_bins
        valid = self.model.valid_bins.cpu().numpy()
        out = {}
        for dim, b in forced.items():
            if dim not in order:
                raise ValueError(f"forced command dim {dim} is not one of 0..{len(order) - 1}")
            j = order.index(dim)
            if not (0 <= int(b) < K and valid[j, int(b)]):
                raise ValueError(f"forced bin {b} is not a valid bin of command dim {dim}")
            out[j] = int(b)
        return out

    @torch.no_grad()
    def sample_logits(self, item: dict) -> torch.Tensor:
        """The head's logits [12, K] in decode order on one ``EpisodeDataset`` sample, teacher-forced
        with the sample's own bins (Q = sigmoid of them for Q models): what the diagnostics under
        benchmarks/ read.  The sample's extra frame (its next state) is not looked at."""
        images = item["images"][None, :self.history].to(self.device)
        text = self.text_encoder.encode([item["instruction"]]).to(self.device)
        tokens = self.model.frame_tokens(images, text)
        if "poses" in item:
            tokens = self.model.add_ego_motion(tokens, item["poses"][None, :self.history].to(self.device))
        actions = self.model.to_decode_order(item["actions"][None].long().to(self.device))
        return self.model(tokens, actions)[0][0]

    @torch.no_grad()
    def tokens(self, images, instruction: str) -> torch.Tensor:
        """images uint8 [history, H, W, 3] + instruction -> the frames' tokens [1, history, S, d]
        (each frame encoded once per instruction: the cache above)."""
        frames = torch.as_tensor(np.asarray(images))
        if frames.dtype != torch.uint8 or frames.shape[:1] != (self.history,) or frames.ndim != 4 \
                or frames.shape[-1] != 3:
            raise ValueError(f"images must be uint8 [{self.history}, H, W, 3], got "
                             f"{frames.dtype} {tuple(frames.shape)}")
        if not isinstance(instruction, str) or not instruction.strip():
            raise ValueError("instruction must be a non-empty string")
        text = self.text_encoder.encode([instruction]).to(self.device)
        toks = []
        for f in frames:
            key = (FrozenFeatureCache.key(f), instruction)
            if key not in self._tokens:
                self._tokens[key] = self.model.frame_tokens(f[None, None].to(self.device), text)[0, 0]
                while len(self._tokens) > self._cache_size:
                    self._tokens.popitem(last=False)
            self._tokens.move_to_end(key)
            toks.append(self._tokens[key])
        return torch.stack(toks)[None]
