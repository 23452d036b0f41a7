"""Several GeRM checkpoints deciding as one: their per-dim values averaged, dim by dim.

Greedy decoding picks each dim's best bin from one network's estimate; where two bins are
close, that network's error decides.  An ensemble decodes the 12 dims together: at dim i
every member reads the same chosen bins of dims < i, the members' values of dim i's bins
are averaged (Q = sigmoid(logit) for Q-learning models, probabilities for imitation ones),
and the best average is every member's bin i.  With one member it is that member's greedy
decode (tests check it).  `germ eval --ensemble RUN ...` evaluates one.

Members must read the same history and decode the same dims in the same order; each keeps
its own encoder and token cache (fine-tunes train the last encoder block), and they share
one sentence encoder.  CPU only: the members' decoders are ``NumpyGreedyDecoder``s.
"""
from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

import numpy as np
import torch
from scipy.special import expit  # sigmoid without overflow at large |logit|

from ... import action_tokenizer
from .modeling_germ import GermPolicy
from .numpy_decode import NumpyGreedyDecoder


def _signature(policy: GermPolicy) -> tuple:
    c = policy.model.config
    return (c.use_q_learning, tuple(c.action_order), c.action_dims, c.num_bins, policy.history_offsets,
            tuple(c.image_size))


class EnsemblePolicy:
    """The ``GermPolicy`` interface (history, history_offsets, reset, act) over several members."""

    def __init__(self, members: list[GermPolicy]):
        if not members:
            raise ValueError("an ensemble needs at least one member")
        first = _signature(members[0])
        for m in members[1:]:
            if _signature(m) != first:
                raise ValueError("ensemble members must share the objective (Q-learning or imitation), the "
                                 "action dims and their order, the bins, the image history and the image size")
        for m in members:
            if m.ego_motion:
                raise ValueError("ensemble members read images and language only (an ego_motion model is not one)")
            if m.numpy_decoder is None:
                raise ValueError("ensemble members decode greedily in NumPy (CPU, no beams or smoothing)")
        self.members = members
        self.model = members[0].model          # config and command order (evaluate.py reads it)
        self.q_values = members[0].model.config.use_q_learning

    @classmethod
    def load(cls, checkpoints: list[str | Path]) -> "EnsemblePolicy":
        first = GermPolicy.load(checkpoints[0])
        return cls([first] + [GermPolicy.load(c, text_encoder=first.text_encoder) for c in checkpoints[1:]])

    @property
    def history(self) -> int:
        return self.members[0].history

    @property
    def history_offsets(self) -> tuple[int, ...]:
        return self.members[0].history_offsets

    def reset(self) -> None:
        for m in self.members:
            m.reset()

    def _values(self, logits: np.ndarray) -> np.ndarray:
        if self.q_values:
            return expit(logits)
        e = np.exp(logits - logits.max())
        return e / e.sum()

    @torch.no_grad()
    def act(self, images, instruction: str) -> tuple[np.ndarray, np.ndarray]:
        """As ``GermPolicy.act``: images uint8 [history, H, W, 3] + instruction -> (bins [12], command [12])."""
        decoders: list[NumpyGreedyDecoder] = [m.numpy_decoder for m in self.members]
        prefixes = [m.model.decode_prefix(m.tokens(images, instruction)) for m in self.members]
        first, n = decoders[0], prefixes[0][1][0][0].shape[1]
        bins = np.zeros(first.dims, np.int64)
        with ExitStack() as held:   # as NumpyGreedyDecoder.decode: its KV buffers, BLAS on one thread
            for dec in decoders:
                held.enter_context(dec._lock)
            held.enter_context(first._blas.limit(limits=1, user_api="blas"))
            outs = []
            for dec, (out, cache) in zip(decoders, prefixes):
                dec.load_prefix(cache)
                outs.append(out)
            for i in range(first.dims):
                value = sum(self._values(dec.logits(o)) for dec, o in zip(decoders, outs)) / len(decoders)
                bins[i] = int(np.argmax(value + first.invalid[i]))
                if i < first.dims - 1:
                    outs = [dec.feed(i, bins[i], n) for dec in decoders]
        command_bins = self.model.to_command_order(torch.from_numpy(bins)[None])[0].numpy().astype(np.int64)
        return command_bins, action_tokenizer.decode(command_bins)
