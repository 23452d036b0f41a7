"""GeRM's configuration: one dataclass, two presets, one model switch.

Model switch (``model``):

=============  ===========  ===========================  ================================
name           decoder FFN  objective                    what it is
=============  ===========  ===========================  ================================
germ           sparse MoE   Q-learning (Q-Transformer)   the paper's model
germ_no_moe    dense        Q-learning                   ablation: no mixture of experts
germ_no_rl     sparse MoE   imitation (cross-entropy)    ablation: no offline RL
rt1            dense        imitation                    RT-1's structure
=============  ===========  ===========================  ================================

All four share the same encoder and the same autoregressive action head
(dim i is conditioned on the chosen bins of dims < i), so a comparison
isolates exactly the FFN type and the objective.

Decode order (``action_order``): the command dims in the order the head decodes them.
The presets decode ``terminate`` first, then vx .. foot_height.  In the command's own
order terminate comes last and is conditioned on the velocity bins the model has just
chosen; trained that way it learnt "zero velocities -> terminate" (on held-out demo steps
it fired on 0 % of non-final steps teacher-forced, 4.2 % decoding freely, 11 % with the
velocities forced to zero) and ended most closed-loop episodes early.  Decided first, it
can only use the images and the instruction.  The dataclass default is the command's
order, which is what checkpoints saved before this field used.

Presets (``preset``):

* ``paper``: EfficientNet-B3 at 300 px, FiLM after each of its 26 MBConv
  blocks, 8 TokenLearner tokens per image, 6 history images, decoder of 8
  layers / 8 heads / width 512, 8 experts top-2.  No offline ImageNet B3
  weights exist here, so the backbone starts random (the paper's is pretrained).
* ``tiny``: ImageNet-pretrained EfficientNet-Lite0 at the simulator's 128 px,
  stem + first ``frozen_blocks`` (15 of 16) MBConv blocks frozen (their per-frame
  output is cached), FiLM on the remaining trainable block, small decoder.  Trains
  on 2 CPU cores in minutes.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass

MODELS = ("germ", "germ_no_moe", "germ_no_rl", "rt1")
COMMAND_ORDER = tuple(range(12))                     # vx, vy, wz, theta1..3, ..., terminate
TERMINATE_FIRST = (11,) + tuple(range(11))
PRESETS = ("paper", "tiny")
NUM_PLACES = 4   # the grounding labels' classes: out of view, left, centre, right (data/grounding_labels.py)


@dataclass
class GermConfig:
    model: str = "germ"                       # one of MODELS
    preset: str = "tiny"                      # one of PRESETS (recorded for model-info / logs)
    # --- vision: FiLM-EfficientNet + TokenLearner ---
    backbone: str = "efficientnet-lite0"      # any name efficientnet-lite-pytorch builds
    pretrained_backbone: bool = True          # ImageNet weights (offline for Lite0 only)
    image_size: tuple[int, int] = (128, 128)  # encoder input (H, W); other sizes are resized
    frozen_blocks: int = 8                    # stem + this many MBConv blocks frozen, no FiLM
    output_stride: int = 32                   # 32: the EfficientNet as built (4 x 4 at 128 px); 16: its last
                                              # stride-2 stage runs at stride 1 with dilated kernels after it
                                              # (DeepLab's atrous trick), a 2x finer map, same weights
    cache_frozen_features: bool = True        # cache the frozen blocks' output per frame (by hash)
    frozen_cache_size: int = 50_000           # frames kept in that cache (LRU)
    freeze_bn: bool = True                    # keep BatchNorm statistics (small batches, exact DDP)
    drop_connect_rate: float = 0.0            # EfficientNet stochastic depth
    feature_dropout: float = 0.0              # in training, drop whole channels of the frozen blocks'
                                              # output: a stand-in for image augmentation, which the
                                              # per-frame feature cache rules out
    history: int = 6                          # images per state (oldest first)
    history_stride: int = 1                   # policy ticks (5 Hz) between them: 3 spans 3 s, not 1 s
    history_ticks: tuple[int, ...] = ()       # or uneven: ticks back of each image, oldest first,
                                              # e.g. (14, 8, 4, 2, 1, 0): the recent past dense
    tokens_per_image: int = 8                 # TokenLearner outputs per image
    token_learner_hidden: int = 64
    spatial_position: bool = False            # a learnt code per feature-map place, added before
                                              # TokenLearner (which otherwise forgets where things are)
    text_dim: int = 384                       # all-MiniLM-L6-v2 sentence embedding
    # --- decoder ---
    d_model: int = 128
    num_layers: int = 4
    num_heads: int = 4
    dropout: float = 0.0
    num_experts: int = 8
    top_k: int = 2
    expert_hidden: int = 128                  # width of one expert MLP (MoE models)
    dense_hidden: int = 256                   # width of the dense FFN (baselines)
    noisy_gating: bool = True                 # softplus noise on the router logits in training
    # --- action head ---
    action_dims: int = 12
    num_bins: int = 256
    action_order: tuple[int, ...] = COMMAND_ORDER  # command dims in decode order (see above)
    ordinal_action_code: bool = False         # add a learnt smooth code of each bin's value to the
                                              # action input embeddings: neighbouring bins alike
    place_token: bool = False                 # a head names the target's place in each frame (the
                                              # grounding loss trains it) and its probabilities are
                                              # added to that frame's tokens: where the target is, as
                                              # an input of the decoder's own
    place_embed_std: float = 0.0              # its embedding's initial std: 0 = a fine-tune starts at
                                              # the checkpoint's policy; the tokens' own is ~1
    ego_motion: bool = False                  # add to each history frame's tokens the robot's pose then,
                                              # seen from the current one (odometry): what the frames
                                              # alone cannot tell apart, the robot stepping or the ball
                                              # rolling aside (not in the paper: images and language)

    def __post_init__(self):
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {self.model!r}")
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {PRESETS}, got {self.preset!r}")
        self.image_size = tuple(int(v) for v in self.image_size)
        if len(self.image_size) != 2 or min(self.image_size) < 32:
            raise ValueError(f"image_size must be (H, W) with both >= 32, got {self.image_size}")
        if self.history < 1 or self.tokens_per_image < 1 or self.history_stride < 1:
            raise ValueError("history, history_stride and tokens_per_image must be >= 1")
        self.history_ticks = check_history_ticks(self.history_ticks, self.history, self.history_stride)
        self.action_order = tuple(int(v) for v in self.action_order)
        if sorted(self.action_order) != list(range(self.action_dims)):
            raise ValueError(f"action_order must be a permutation of 0..{self.action_dims - 1}, "
                             f"got {self.action_order}")
        if self.output_stride not in (16, 32):
            raise ValueError(f"output_stride must be 16 or 32, got {self.output_stride}")
        if not 0.0 <= self.feature_dropout < 1.0:
            raise ValueError(f"feature_dropout must be in [0, 1), got {self.feature_dropout}")
        if not (self.place_embed_std >= 0 and math.isfinite(self.place_embed_std)):
            raise ValueError(f"place_embed_std must be a finite number >= 0, got {self.place_embed_std}")

    @property
    def history_offsets(self) -> tuple[int, ...]:
        """Ticks back of each history image, oldest first (the last is 0, the current one)."""
        return self.history_ticks or tuple(range((self.history - 1) * self.history_stride, -1, -self.history_stride))

    @property
    def transition_ticks(self) -> int:
        """Ticks between a training sample's state and its next state (data/dataset.py state_windows)."""
        return 1 if self.history_ticks else self.history_stride

    @property
    def use_moe(self) -> bool:
        return self.model in ("germ", "germ_no_rl")

    @property
    def use_q_learning(self) -> bool:
        return self.model in ("germ", "germ_no_moe")

    @classmethod
    def from_preset(cls, preset: str = "tiny", model: str = "germ", **overrides) -> "GermConfig":
        if preset not in PRESETS:
            raise ValueError(f"preset must be one of {PRESETS}, got {preset!r}")
        values = dict(_PRESETS[preset], preset=preset, model=model)
        unknown = set(overrides) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown config fields: {sorted(unknown)}")
        values.update(overrides)
        return cls(**values)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["image_size"] = list(self.image_size)
        d["action_order"] = list(self.action_order)
        d["history_ticks"] = list(self.history_ticks)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "GermConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown config fields: {sorted(unknown)}")
        return cls(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)


def parse_overrides(items) -> dict:
    """``--set FIELD=VALUE`` items as a dict for ``GermConfig.from_preset``: each VALUE read as
    JSON (``d_model=256``, ``spatial_position=true``), else kept as a string; ValueError
    for an item without ``=``.  The field names are checked by ``from_preset``."""
    overrides = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set expects FIELD=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            overrides[k] = json.loads(v)
        except json.JSONDecodeError:
            overrides[k] = v
    return overrides


def check_history_ticks(ticks, history: int, stride: int) -> tuple[int, ...]:
    """``ticks`` as a tuple, or ValueError: empty, or ``history`` strictly decreasing values
    ending at 0, and then no stride (they replace it)."""
    ticks = tuple(int(k) for k in ticks)
    if ticks and (len(ticks) != history or ticks[-1] != 0 or any(a <= b for a, b in zip(ticks, ticks[1:]))):
        raise ValueError(f"history_ticks must be {history} strictly decreasing ticks ending at 0, got {list(ticks)}")
    if ticks and stride != 1:
        raise ValueError("history_ticks replaces history_stride: leave the stride at 1")
    return ticks


_PRESETS: dict[str, dict] = {
    "paper": dict(
        backbone="efficientnet-b3", pretrained_backbone=False, image_size=(300, 300),
        frozen_blocks=0, cache_frozen_features=False, freeze_bn=False, drop_connect_rate=0.2,
        d_model=512, num_layers=8, num_heads=8, num_experts=8, top_k=2,
        expert_hidden=896, dense_hidden=1024, dropout=0.1, action_order=TERMINATE_FIRST,
    ),
    "tiny": dict(
        backbone="efficientnet-lite0", pretrained_backbone=True, image_size=(128, 128),
        # Only the last MBConv block (and the head) train: the k5 192-channel blocks before it
        # cost 5-10x the samples/s on 2 CPU cores, and steps matter more here than depth.
        frozen_blocks=15, frozen_cache_size=250_000, cache_frozen_features=True, freeze_bn=True,
        drop_connect_rate=0.0, d_model=128, num_layers=4, num_heads=4, num_experts=8, top_k=2,
        expert_hidden=128, dense_hidden=256, dropout=0.0, action_order=TERMINATE_FIRST,
    ),
}
