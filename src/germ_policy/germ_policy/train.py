"""Train GeRM or a baseline from episode bags (``germ train`` / ``ros2 run germ_policy train``).

    germ train --data bags/DATASET [--data ...] --demo-ratio 0.7569 --model germ \
               --preset tiny --steps N --batch-size B --out runs/NAME [--resume]

One step, read top to bottom in ``TrainingObjective.forward``:
  * Q models (germ, germ_no_moe): online net on s_t = images[:6] teacher-forced with the
    dataset bins; EMA target net on all the sample's images gives the TD targets (next dim
    on s_t, first dim on the next state = the last 6 images: images[1:] of 7, or images[6:]
    of 12 with uneven history_ticks); Q-Transformer loss + MoE balancing loss.
  * imitation models (germ_no_rl, rt1): cross-entropy over bins + MoE balancing loss.
  * with ``--bc-weight W`` (Q models): + W x that cross-entropy over the Q-logits, on the
    demonstrations of the batch only (a behaviour-cloning regulariser, as in TD3+BC).
  * with ``--grounding-weight W`` (any model): + W x cross-entropy of a linear head that names
    the instructed target's place (out of view / left / centre / right) from each state
    frame's tokens (data/grounding_labels.py).  The head is a training device: it is saved
    for --resume but is not part of the policy; with ``--set place_token=true`` it is the
    model's own place head instead, whose output the action head reads.
  * with ``--swap-grounding-weight W`` (needs the grounding loss): + W x the same head's
    cross-entropy on the current frame encoded with the instruction naming another object of
    the scene (a distractor, another letter box, the other tunnel) against that object's place:
    the same pixels, other words, another answer.  The grounding alone confused objects that
    share a colour or a shape (docs/results.md, forty-first session).
  * with ``--pass-weight W`` (any model): + W x cross-entropy of a linear head that says, from
    all the state frames' tokens, where the stop ball will pass the robot (left / through /
    right: ``grounding_labels.ball_pass_sides``), a side no single frame shows; the policies
    stepped to it at chance (benchmarks/ball_motion_probe.py).  A training device, like the
    grounding head.
  * with ``--keyframe-weight K``: the steps where a turn on the spot starts or ends weigh K
    times the others in the batch mean.  With an image history a policy can read its own
    last motion and copy it (the "copycat" problem of imitation with history, Wen et al.
    2020/2021): it then keeps searching past the target, the one step where the expert stops.
  * with ``--mirror [FAMILIES]``: those families' episodes are also drawn mirrored left-right
    (frames flipped, vy and wz negated: data/mirror.py), as samples of their own.

Reproducible and resumable: the batch of step k and every random draw inside it
depend only on (seed, k, rank), so ``--resume`` after a kill continues exactly
the run that would have happened.  Checkpoints (model + target + optimizer as
safetensors, config and trainer state as JSON) are written to a temp folder and
renamed, then ``latest.json`` is replaced atomically.  ``--init CKPT`` fine-tunes:
a new run whose weights start as CKPT's.

DDP: run under ``torchrun --nproc_per_node N -m germ_policy.train ...`` (gloo on
CPU, NCCL on CUDA).  The global batch (``--batch-size``) is split across ranks.
On CUDA the forward runs under bf16 autocast.
"""
from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import json
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from safetensors.torch import load_file, save_file
from torch import nn
from tqdm import tqdm

from quard_sim.tasks.vocabulary import FAMILIES

from .action_tokenizer import snap_to_grid
from .data.dataset import sample_weights
from .data.mirror import MIRROR_FAMILIES
from .policies.germ.configuration_germ import MODELS, PRESETS, GermConfig, parse_overrides
from .policies.germ.modeling_germ import GermModel, load_pretrained, resolve_checkpoint, save_pretrained
from .rl.imitation_loss import demo_cross_entropy, imitation_loss
from .rl.q_learning_loss import TD_LOSSES, q_learning_loss, q_learning_targets

PAPER_DEMO_RATIO = 0.7569


@dataclass
class TrainConfig:
    """Every hyper-parameter of a training run (saved to ``train_config.json``)."""
    data: list[str] = field(default_factory=list)   # bag folders (each holds episode bags)
    synthetic_episodes: int = 0        # >0: use the synthetic toy dataset instead of bags
    demo_ratio: float | None = PAPER_DEMO_RATIO   # fraction of demo samples per batch; None = as stored
    balance_families: bool = False     # draw every task family equally often (within demos and within
                                       # sub-optimal data), not in proportion to its steps
    mirror: list[str] = field(default_factory=list)  # also train on these families' episodes mirrored
                                       # left-right (data/mirror.py: against the one-sided turns)
    mirror_in_view_only: bool = False  # ... only the steps with the target in view (not the search)
    dagger_in_view_only: bool = False  # learn DAgger bags' expert labels only where the current frame
                                       # shows the target (the labeller's search turns made it spin)
    model: str = "germ"                # germ | germ_no_moe | germ_no_rl | rt1
    preset: str = "tiny"               # paper | tiny
    model_overrides: dict = field(default_factory=dict)  # GermConfig fields to change
    out: str = "runs/germ"
    resume: bool = False               # continue the run in ``out`` from its latest checkpoint
    init: str = ""                     # fine-tune: start a new run from this checkpoint's weights
                                       # (run dir or checkpoint dir; fresh optimizer and schedule)
    steps: int = 1000
    batch_size: int = 16               # global batch, split across DDP ranks
    lr: float = 3e-4
    encoder_lr_scale: float = 1.0      # the pretrained EfficientNet's trainable layers learn at this share of lr
                                       # (FiLM, TokenLearner and the decoder at lr), so that newly unfrozen
                                       # ImageNet blocks (--set frozen_blocks=N) move less than fresh layers
    weight_decay: float = 0.01
    warmup_steps: int = 50
    min_lr_fraction: float = 0.1       # cosine decay to this fraction of lr
    grad_clip: float = 1.0
    gamma: float = 0.999               # discount (the dataset's MC returns use the same).  At 5 Hz a 30 s
                                       # episode is 150 steps: at 0.98 its first steps' Q was ~0.05, hardly
                                       # above the conservative term's floor; 0.999 lifted a fine-tune of
                                       # the checkpoint from 47 to 56 % (docs/results.md, 32nd session)
    alpha: float = 30.0                # weight of the conservative regulariser (unseen bins -> 0); it scales
                                       # a mean over 255 bins, and 1.0 was too weak to separate the gaits
                                       # (docs/germ_model.md)
    td_loss: str = "mse"               # Q models: "mse" (the paper's) or "bce", the same two terms as sigmoid
                                       # cross-entropies: same fixed point, a gradient that does not fade
                                       # for bins near 0 (rl/q_learning_loss.py)
    neighbour_bins: int = 0            # Q models: bins within this many of the data bin are regressed to a tent
                                       # below its target and spared the conservative term (0 = the paper's);
                                       # a continuous action spread over many bins is otherwise held near 0
    velocity_grid: bool = False        # train on the data's vx / vy / wz snapped to a coarse grid of values
                                       # (action_tokenizer.snap_to_grid) so that a continuous turn or sidestep
                                       # pools its samples in a few bins; the head keeps its 256 bins.  It did
                                       # not make the head fit the stop sidesteps (docs/results.md, 40th session)
    target_tau: float = 0.01           # EMA rate of the target network per step
    mc_lower_bound: bool = True        # TD target >= Monte-Carlo return
    mc_mix: float = 0.0                # Q models: TD target <- (1 - mc_mix) TD + mc_mix * MC return, so that a
                                       # failure's 0 reaches its early steps at once (0 = the paper's one-step
                                       # TD; rl/q_learning_loss.py)
    aux_weight: float = 0.01           # weight of the MoE load-balancing loss
    grounding_weight: float = 0.0      # weight of the auxiliary target-place loss on the image tokens
                                       # (0 = off); the policies did not learn which object is named
    swap_grounding_weight: float = 0.0  # + this x the grounding loss on the current frame with the words
                                       # changed: the instruction naming another object of the scene, and
                                       # that object's place (0 = off; needs grounding_weight > 0).  The
                                       # grounding head put a "blue cylinder" where a green one stood
    pass_weight: float = 0.0           # weight of the auxiliary loss naming where the stop ball will pass,
                                       # from the whole image history's tokens (0 = off)
    keyframe_weight: float = 1.0       # loss weight of the steps that start or end a turn on the spot,
                                       # against the copycat problem (1 = off; data/dataset.py "keyframe")
    sidestep_keyframes: bool = False   # keyframes also where a sidestep starts, ends or changes side (the
                                       # stop ball's side is decided there; the head fitted it at chance)
    bc_weight: float = 0.0             # Q models: + this x cross-entropy of the demonstrations' bins over
                                       # the Q-logits (0 = off, the paper's objective): TD regression
                                       # separates similar states' actions weakly (rl/imitation_loss.py)
    seed: int = 0
    log_every: int = 10
    save_every: int = 200
    keep_checkpoints: int = 3
    workers: int = 0                   # DataLoader worker processes
    cache_episodes: int = 1024         # decoded episodes kept in memory (~5 MB each at 128 px); random
                                       # batches over a small cache decode a whole bag per sample (a
                                       # mix larger than it trains ~3x slower: raise it if RAM allows)
    threads: int | None = None         # torch CPU threads per process (None: torch's default)
    text_cache: str | None = None      # sentence-embedding disk cache (default ~/.cache/germ_policy)
    frozen_cache_file: str | None = None  # safetensors file of frozen encoder features shared by runs
    tensorboard: bool = True
    progress: bool = True


# ------------------------------------------------------------------------- data
def build_dataset(cfg: TrainConfig, model_cfg: GermConfig):
    if cfg.synthetic_episodes > 0:
        if cfg.grounding_weight > 0 or cfg.pass_weight > 0 or cfg.swap_grounding_weight > 0:
            raise SystemExit("train: --grounding-weight, --swap-grounding-weight and --pass-weight need episode "
                             "bags (the synthetic toy data has no scenes)")
        if cfg.balance_families or cfg.mirror:
            raise SystemExit("train: --balance-families and --mirror need episode bags (the synthetic toy data "
                             "has no families)")
        if model_cfg.ego_motion:
            raise SystemExit("train: ego_motion needs episode bags (their /odom); the synthetic toy data has none")
        from .synthetic_dataset import SyntheticEpisodeDataset
        return SyntheticEpisodeDataset(cfg.synthetic_episodes, seed=cfg.seed, history=model_cfg.history,
                                       gamma=cfg.gamma, image_size=model_cfg.image_size,
                                       history_stride=model_cfg.history_stride,
                                       history_ticks=model_cfg.history_ticks)
    if not cfg.data:
        raise SystemExit("train: give --data BAG_FOLDER (repeatable) or --synthetic-episodes N")
    from .data.dataset import EpisodeDataset, split_root
    for d in cfg.data:
        try:
            folder, _ = split_root(d)
        except ValueError as exc:
            raise SystemExit(f"train: --data {exc}") from None
        if not folder.is_dir():
            raise SystemExit(f"train: --data {d}: {folder} is not a folder")
    h, w = model_cfg.image_size
    return EpisodeDataset(cfg.data, history=model_cfg.history, history_stride=model_cfg.history_stride,
                          history_ticks=model_cfg.history_ticks, gamma=cfg.gamma,
                          image_size=h if h == w else None, progress=cfg.progress,
                          cache_episodes=cfg.cache_episodes,
                          target_places=(cfg.grounding_weight > 0 or cfg.pass_weight > 0 or cfg.mirror_in_view_only
                                         or cfg.dagger_in_view_only),
                          named_others=cfg.swap_grounding_weight > 0,
                          ego_motion=model_cfg.ego_motion,
                          mirror_families=tuple(cfg.mirror), mirror_in_view_only=cfg.mirror_in_view_only,
                          dagger_in_view_only=cfg.dagger_in_view_only,
                          sidestep_keyframes=cfg.sidestep_keyframes)


@torch.no_grad()
def warm_frozen_cache(model: GermModel, dataset, progress: bool, file: str | None = None) -> None:
    """Fill the frozen-feature cache episode by episode before the first step (batched: the
    first epoch would otherwise encode every frame on its own, ~20x slower).  With ``file``,
    start from the features saved there (pretrained ImageNet weights only: a trained
    encoder's features differ) and write back the union, so runs on the same bags share them."""
    cache = model.frozen_cache
    if cache is None or not hasattr(dataset, "episode_frames"):
        return
    tag = model.frozen_tag()
    if file and not model.config.pretrained_backbone:
        print("train: --frozen-cache needs the pretrained backbone (random weights differ per run); ignored")
        file = None
    if file and Path(file).exists():
        try:
            print(f"train: {cache.load(file, tag)} frozen features from {file}")
        except ValueError as exc:  # e.g. the file of the checkpoint's prefix after --set frozen_blocks
            raise SystemExit(f"train: --frozen-cache {exc}; pass another file (it is created)") from None
    # Mirrored episodes are other frames: their features are cached too.
    views = [(ep, False) for ep in range(len(dataset.episodes))]
    views += [(ep, True) for ep in getattr(dataset, "mirrored_episodes", [])]
    if len(dataset) > cache.max_items:
        print(f"train: {len(dataset)} frames exceed frozen_cache_size {cache.max_items}; caching as they come")
        return
    from .data.episode_bag import BagError
    model.train()  # puts the frozen blocks' BatchNorm in eval mode (a fresh module is in train mode)
    device, added = next(model.parameters()).device, 0
    for ep, mirrored in tqdm(views, desc="caching frozen features", unit="episode", disable=not progress):
        try:
            frames = torch.from_numpy(dataset.episode_frames(ep, mirrored)).to(device)
        except (BagError, OSError, ValueError) as exc:  # a damaged bag: the dataset skips it when sampled
            print(f"train: not caching episode {dataset.episodes[ep].name}: {exc}")
            continue
        added += cache.fill(frames, model.encoder.frozen_features)
    if file and added:
        try:
            cache.save(file, tag)
        except OSError as exc:  # the features are in memory: train on, the next run recomputes them
            print(f"train: could not write the frozen-feature cache {file}: {exc}; training goes on without it")


class StepBatchSampler:
    """Yields, for steps start..steps-1, this rank's share of the step's global batch.

    The global batch of step k is drawn (with replacement, by ``sample_weights``)
    from a generator seeded by (seed, k) alone, so resuming at any step and any
    number of workers reproduce the same batches.
    """

    def __init__(self, is_demo: np.ndarray, demo_ratio: float | None, batch_size: int, seed: int,
                 start: int, steps: int, rank: int = 0, world: int = 1, groups: np.ndarray | None = None):
        self.weights = torch.as_tensor(sample_weights(is_demo, demo_ratio, groups), dtype=torch.double)
        self.batch_size, self.seed, self.start, self.steps = batch_size, seed, start, steps
        self.rank, self.world = rank, world

    def __len__(self) -> int:
        return max(0, self.steps - self.start)

    def __iter__(self):
        for step in range(self.start, self.steps):
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + step)
            idx = torch.multinomial(self.weights, self.batch_size, replacement=True, generator=g)
            yield idx[self.rank::self.world].tolist()


# ------------------------------------------------------------------------- objective
class TrainingObjective(nn.Module):
    """Online model (+ EMA target for Q models) -> (loss, metrics).  DDP wraps this module."""

    def __init__(self, model: GermModel, cfg: TrainConfig):
        super().__init__()
        self.model = model
        self.cfg = cfg
        # Kept out of the module tree: DDP must neither sync nor see the target network.
        self.__dict__["target"] = None
        if model.config.use_q_learning:
            target = copy.deepcopy(model)
            target.requires_grad_(False)
            target.frozen_cache = model.frozen_cache  # same frozen weights: share the cache
            self.__dict__["target"] = target
        self.grounding_head = None
        if cfg.swap_grounding_weight > 0 and cfg.grounding_weight <= 0:
            raise ValueError("swap_grounding_weight needs grounding_weight > 0: it trains the same place head")
        if model.config.place_token and cfg.grounding_weight <= 0:
            raise ValueError("place_token needs grounding_weight > 0: the grounding loss trains its place head")
        if cfg.grounding_weight > 0 and not model.config.place_token:   # else the model's own place head
            from .data.grounding_labels import PLACES
            c = model.config
            self.grounding_head = nn.Linear(c.tokens_per_image * c.d_model, len(PLACES))
        self.pass_head = None
        if cfg.pass_weight > 0:   # left / through / right, from every state frame: the drift
            c = model.config
            self.pass_head = nn.Linear(c.history * c.tokens_per_image * c.d_model, 3)

    def forward(self, images, text, actions, reward, done, mc_return, target_place=None, keyframe=None,
                is_demo=None, ball_pass=None, poses=None, other_text=None, other_place=None, weight=None):
        H = self.model.config.history
        if self.cfg.velocity_grid:
            actions = torch.from_numpy(snap_to_grid(actions.cpu().numpy())).to(actions.device)
        actions = self.model.to_decode_order(actions)   # everything below works in decode order
        tokens = self.model.frame_tokens(images[:, :H], text)
        state_poses, next_poses = (None, None) if poses is None else (poses[:, :H], poses[:, -H:])
        logits, aux = self.model(self.model.add_ego_motion(tokens, state_poses), actions)
        grounding = self._grounding_loss(tokens, target_place)
        swapped = self._swap_grounding_loss(images[:, H - 1:H], other_text, other_place)
        passing = self._pass_loss(tokens, ball_pass)
        weights = self._sample_weights(keyframe, weight)
        if self.target is None:
            loss, metrics = imitation_loss(logits, actions, weights)
        else:
            with torch.no_grad():
                self.target.eval()  # clean targets: no gate noise, no dropout
                t_tokens = self.target.frame_tokens(images, text)                  # s_t and s_{t+1}
                t_logits, _ = self.target(self.target.add_ego_motion(t_tokens[:, :H], state_poses), actions)
                next_first = self.target.first_dim_logits(                        # the last H frames
                    self.target.add_ego_motion(t_tokens[:, -H:], next_poses))
            valid = self.model.valid_bins.to(logits.device)
            # A transition may span several ticks (the dataset's next state): discount them all.
            gamma = self.cfg.gamma ** self.model.config.transition_ticks
            targets = q_learning_targets(t_logits.float(), next_first.float(), reward, done, mc_return,
                                         gamma, self.cfg.mc_lower_bound, valid, self.cfg.mc_mix)
            loss, metrics = q_learning_loss(logits.float(), actions, targets, self.cfg.alpha, valid, weights,
                                            self.cfg.td_loss, self.cfg.neighbour_bins)
            if self.cfg.bc_weight > 0:
                if is_demo is None:
                    raise ValueError("bc_weight > 0 needs the is_demo flags of the batch")
                bc = demo_cross_entropy(logits.float(), actions, is_demo, valid, weights)
                metrics["bc_loss"] = bc.detach()
                loss = loss + self.cfg.bc_weight * bc
        metrics["aux_loss"] = aux.detach()
        loss = loss + self.cfg.aux_weight * aux
        if grounding is not None:
            metrics["grounding_loss"], metrics["grounding_accuracy"] = grounding[0].detach(), grounding[1]
            loss = loss + self.cfg.grounding_weight * grounding[0]
        if swapped is not None:
            metrics["swap_grounding_loss"], metrics["swap_grounding_accuracy"] = swapped[0].detach(), swapped[1]
            loss = loss + self.cfg.swap_grounding_weight * swapped[0]
        if passing is not None:
            metrics["pass_loss"], metrics["pass_accuracy"] = passing[0].detach(), passing[1]
            loss = loss + self.cfg.pass_weight * passing[0]
        return loss, metrics

    def _sample_weights(self, keyframe, weight=None):
        """keyframe_weight on the steps that start or end a turn on the spot, 1 elsewhere; times
        the dataset's own sample weights (0 for a DAgger label it leaves out) if given."""
        w = None
        if self.cfg.keyframe_weight != 1.0:
            if keyframe is None:
                raise ValueError("keyframe_weight != 1 needs the keyframe flags of the batch")
            w = 1.0 + (self.cfg.keyframe_weight - 1.0) * keyframe.float()
        if weight is not None and not bool((weight == 1.0).all()):
            w = weight.float() if w is None else w * weight
        return w

    def _grounding_loss(self, tokens, target_place):
        """Cross-entropy of the target's place from each state frame's tokens, and its accuracy."""
        if self.cfg.grounding_weight <= 0:
            return None
        if target_place is None:
            raise ValueError("grounding_weight > 0 needs target_place labels in the batch (episode bags)")
        logits = self._place_logits(tokens)
        return self._known_cross_entropy(logits.reshape(-1, logits.shape[-1]), target_place.reshape(-1))

    def _swap_grounding_loss(self, frame, other_text, other_place):
        """The same place head on the current frame encoded with the instruction naming another
        object: the words change, the answer must follow them."""
        if self.cfg.swap_grounding_weight <= 0:
            return None
        if other_text is None or other_place is None:
            raise ValueError("swap_grounding_weight > 0 needs other_text and other_place (named_others samples)")
        logits = self._place_logits(self.model.frame_tokens(frame, other_text))[:, 0]   # [B, places]
        return self._known_cross_entropy(logits, other_place.reshape(-1))

    def _place_logits(self, tokens):
        """[B, F, S, d] tokens -> [B, F, places] logits of the grounding head (or the model's place head)."""
        if self.grounding_head is None:
            return self.model.place_logits(tokens).float()
        return self.grounding_head(tokens.flatten(2).float())

    def _pass_loss(self, tokens, ball_pass):
        """Cross-entropy of where the stop ball will pass, from all state frames' tokens, and its accuracy."""
        if self.pass_head is None:
            return None
        if ball_pass is None:
            raise ValueError("pass_weight > 0 needs ball_pass labels in the batch (episode bags)")
        from .data.grounding_labels import PASS_LEFT
        labels = ball_pass.reshape(-1)
        return self._known_cross_entropy(self.pass_head(tokens.flatten(1).float()),
                                         torch.where(labels >= 0, labels - PASS_LEFT, labels))

    @staticmethod
    def _known_cross_entropy(logits, labels):
        """Cross-entropy and accuracy over the labels >= 0 (a zero that keeps the graph if none is)."""
        known = labels >= 0
        if not bool(known.any()):  # e.g. a batch without a labelled frame (or stop ball)
            zero = logits.sum() * 0.0
            return zero, zero.detach()
        flat = logits[known]
        ce = nn.functional.cross_entropy(flat, labels[known])
        return ce, (flat.argmax(-1) == labels[known]).float().mean()

    @torch.no_grad()
    def update_target(self) -> None:
        if self.target is None:
            return
        tau = self.cfg.target_tau
        for p_t, p in zip(self.target.parameters(), self.model.parameters()):
            p_t.lerp_(p, tau)
        for b_t, b in zip(self.target.buffers(), self.model.buffers()):
            b_t.copy_(b)


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up, then cosine decay to min_lr_fraction * lr."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    frac = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * (cfg.min_lr_fraction + (1 - cfg.min_lr_fraction) * 0.5 * (1 + math.cos(math.pi * min(1.0, frac))))


BACKBONE_PREFIX = "encoder.net."   # the pretrained EfficientNet inside the model (FiLM lives beside it)


def make_optimizer(module: nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    """AdamW; matrices decay, biases / norms / embeddings do not.  Each group carries an ``lr_scale``
    that the training loop multiplies into the schedule's lr: ``encoder_lr_scale`` for the backbone's
    trainable layers (separate groups only when it is not 1, so runs saved before it resume)."""
    split = cfg.encoder_lr_scale != 1.0
    keys = [(decay, backbone) for backbone in ((False, True) if split else (False,)) for decay in (True, False)]
    params: dict[tuple[bool, bool], list] = {k: [] for k in keys}
    for name, p in module.named_parameters():
        if p.requires_grad:
            params[(p.ndim >= 2 and "embed" not in name, split and BACKBONE_PREFIX in name)].append(p)
    return torch.optim.AdamW([{"params": params[k], "weight_decay": cfg.weight_decay if k[0] else 0.0,
                               "lr_scale": cfg.encoder_lr_scale if k[1] else 1.0} for k in keys], lr=cfg.lr)


# ------------------------------------------------------------------------- checkpoints
def _saved_parts(objective: TrainingObjective) -> list[tuple[nn.Module | None, str]]:
    """What a checkpoint holds besides the model and the optimizer (None: not in this run)."""
    return [(objective.target, "target.safetensors"), (objective.grounding_head, "grounding_head.safetensors"),
            (objective.pass_head, "pass_head.safetensors")]


def load_place_head(run: str | Path) -> tuple[GermModel, nn.Module]:
    """(model, place head) of a run trained with the grounding loss: the model's own place head
    (place_token), else the grounding head saved beside its latest checkpoint.  For benchmarks."""
    ckpt = resolve_checkpoint(run)
    model = load_pretrained(ckpt).eval()
    if model.config.place_token:
        return model, model.place_head
    head_file = ckpt.parent / "grounding_head.safetensors"
    if not head_file.is_file():
        raise SystemExit(f"{run}: no grounding_head.safetensors beside {ckpt} (trained without --grounding-weight?)")
    state = load_file(str(head_file))
    head = nn.Linear(state["weight"].shape[1], state["weight"].shape[0])
    head.load_state_dict(state)
    return model, head.eval()


def save_checkpoint(run: Path, step: int, objective: TrainingObjective, opt: torch.optim.Optimizer,
                    cfg: TrainConfig, keep: int) -> Path:
    name = f"step_{step:07d}"
    final = run / "checkpoints" / name
    tmp = run / "checkpoints" / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_pretrained(objective.model, tmp / "model", extra={"step": step, "train": dataclasses.asdict(cfg)})
    for part, file in _saved_parts(objective):
        if part is not None:
            save_file({k: v.contiguous() for k, v in part.state_dict().items()}, str(tmp / file))
    st = opt.state_dict()
    tensors = {f"{i}.{k}": v.contiguous() for i, s in st["state"].items() for k, v in s.items()}
    save_file(tensors, str(tmp / "optimizer.safetensors"))
    (tmp / "trainer.json").write_text(json.dumps({"step": step, "param_groups": st["param_groups"]}, indent=2))
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    latest_tmp = run / f".latest.json.{os.getpid()}"
    latest_tmp.write_text(json.dumps({"checkpoint": f"checkpoints/{name}", "step": step}))
    os.replace(latest_tmp, run / "latest.json")
    old = sorted(p for p in (run / "checkpoints").glob("step_*") if p.is_dir())
    for p in old[:-keep]:
        shutil.rmtree(p, ignore_errors=True)
    return final


# What a resumed run must share with the run it continues (--steps, threads, logging may change).
RUN_DEFINING = ("data", "synthetic_episodes", "demo_ratio", "balance_families", "mirror", "mirror_in_view_only",
                "dagger_in_view_only",
                "model", "preset", "model_overrides", "batch_size", "lr", "weight_decay", "warmup_steps",
                "min_lr_fraction", "grad_clip", "gamma", "alpha", "td_loss", "neighbour_bins", "velocity_grid",
                "target_tau", "mc_lower_bound", "mc_mix", "aux_weight", "grounding_weight", "swap_grounding_weight",
                "pass_weight", "keyframe_weight", "sidestep_keyframes", "bc_weight",
                "seed", "init")


def _jsonable(v):
    return json.loads(json.dumps(v))


def load_checkpoint(run: Path, objective: TrainingObjective, opt: torch.optim.Optimizer) -> int:
    """Restore model, target and optimizer from ``run/latest.json``; returns the step to continue at."""
    latest = json.loads((run / "latest.json").read_text())
    ckpt = run / latest["checkpoint"]
    saved = load_pretrained(ckpt / "model")
    if saved.config.to_dict() != objective.model.config.to_dict():
        raise SystemExit(f"train: --resume: the checkpoint's model config differs from the requested one "
                         f"(checkpoint: {saved.config.model}/{saved.config.preset}); use the same options")
    saved_train = json.loads((ckpt / "model" / "config.json").read_text()).get("train", {})
    changed = [k for k in RUN_DEFINING if k in saved_train and saved_train[k] != _jsonable(getattr(objective.cfg, k))]
    if changed:
        raise SystemExit("train: --resume: " + ", ".join(
            f"{k} was {saved_train[k]!r}, now {getattr(objective.cfg, k)!r}" for k in changed)
            + "; a resumed run must see the same data and hyper-parameters (only --steps may grow)")
    objective.model.load_state_dict(saved.state_dict())
    for part, file in _saved_parts(objective):
        if part is not None:
            part.load_state_dict(load_file(str(ckpt / file)))
    flat = load_file(str(ckpt / "optimizer.safetensors"))
    state: dict[int, dict] = {}
    for key, v in flat.items():
        i, name = key.split(".", 1)
        state.setdefault(int(i), {})[name] = v
    groups = json.loads((ckpt / "trainer.json").read_text())["param_groups"]
    opt.load_state_dict({"state": state, "param_groups": groups})
    return int(latest["step"])


# A decoder block's residual branches end in these; zeroed, the block passes its input through.
IDENTITY_ZEROS = ("attn.out.weight", "attn.out.bias", "ffn.w2", "ffn.b2", "ffn.fc2.weight", "ffn.fc2.bias")


def init_weights(path: str, objective: TrainingObjective) -> None:
    """Fine-tuning: model and target network start as the checkpoint's model.

    The configs must match, except that the new one may freeze fewer encoder blocks: the
    blocks it unfreezes keep their (pretrained, checkpointed) weights and get a FiLM that
    starts as the identity, so the fine-tune starts from exactly the checkpoint's policy.
    It may also keep fewer history images: their tokens keep the position embeddings of the
    checkpoint's most recent frames; and space them differently (history_stride, history_ticks): the same
    weights then see frames further apart and learn to read them.  And it may add TokenLearner's
    spatial position code (spatial_position) or the action bins' ordinal code (ordinal_action_code),
    which start at zero, or the place token (place_token: a fresh place head, its embedding at zero
    unless place_embed_std says otherwise) or ego-motion (ego_motion: its output at zero).  And it may
    have more decoder layers (num_layers): the new blocks go on top
    with their attention output and FFN output projections at zero, so each starts as the identity
    (the residual stream passes through) and the grown model decides exactly as the checkpoint.
    And its encoder may end at another output_stride: the same weights on a finer (or coarser) map.
    And germ and germ_no_rl may start from each other: the same network, only the objective that
    reads its head's outputs (sigmoid Q-values / softmax logits) differs.  And the training-only
    noise (dropout, feature_dropout, drop_connect_rate) may be set anew: the same weights."""
    saved = load_pretrained(resolve_checkpoint(path))
    ours, theirs = objective.model.config.to_dict(), saved.config.to_dict()
    diff = sorted(k for k in ours if ours.get(k) != theirs.get(k))
    shrinkable = ("frozen_blocks", "history")
    growable = ("num_layers",)
    spacing = ("history_stride", "history_ticks")
    resolution = ("output_stride",)   # the same weights on a finer or coarser map
    noise = ("dropout", "feature_dropout", "drop_connect_rate")   # training only, no weights
    objectives = ("model",) if {ours["model"], theirs.get("model")} <= {"germ", "germ_no_rl"} else ()
    added = ("spatial_position", "ordinal_action_code", "place_token", "place_embed_std", "ego_motion")   # off there, on here
    if any(k not in spacing + resolution + noise + objectives and not (k in added and ours[k] and not theirs.get(k))
           and not (k in shrinkable and ours[k] < theirs[k]) and not (k in growable and ours[k] > theirs[k])
           for k in diff):
        raise SystemExit(f"train: --init {path}: its model config differs from the requested one in {diff}"
                         " (only history_stride / history_ticks / output_stride, frozen_blocks and history downwards,"
                         " num_layers upwards, dropout / feature_dropout / drop_connect_rate, and spatial_position / ordinal_action_code / place_token / ego_motion"
                         " switched on may differ; germ and germ_no_rl may start from each other)")
    if "model" in diff:
        print(f"train: a {ours['model']} model from {path}'s {theirs['model']} weights (the same network)")
    if any(k in diff for k in spacing):
        print(f"train: history images {list(objective.model.config.history_offsets)} ticks back instead of "
              f"{list(saved.config.history_offsets)}")
    state = saved.state_dict()
    if "history" in diff:  # the checkpoint's pos_embed: its frames' tokens, then the action positions
        S = ours["tokens_per_image"]
        old = state["pos_embed"]
        state["pos_embed"] = torch.cat([old[(theirs["history"] - ours["history"]) * S:theirs["history"] * S],
                                        old[theirs["history"] * S:]])
        print(f"train: {ours['history']} history images instead of {theirs['history']}, the most recent ones' positions")
    if "frozen_blocks" in diff:  # films.j of the checkpoint follows block theirs_fb + j: renumber from ours_fb
        shift = theirs["frozen_blocks"] - ours["frozen_blocks"]
        prefix = "encoder.films."
        renamed = {k: v for k, v in objective.model.state_dict().items() if k.startswith(prefix)}  # identity
        for k, v in state.items():
            if k.startswith(prefix):
                j, rest = k[len(prefix):].split(".", 1)
                k = f"{prefix}{int(j) + shift}.{rest}"
            renamed[k] = v
        state = renamed
        print(f"train: {shift} more encoder blocks trainable than in {path}, their FiLM starting as identity")
    if "spatial_position" in diff:
        state["token_learner.position"] = objective.model.token_learner.position.detach().clone()  # zeros
        print("train: TokenLearner's spatial position code added, starting at zero")
    if "ordinal_action_code" in diff:
        state["action_code"] = objective.model.action_code.detach().clone()  # zeros
        print("train: the ordinal code of the action bins added, starting at zero")
    if "place_token" in diff:   # a fresh head; the embedding as the config starts it
        for part in ("place_head", "place_embed"):
            for k, v in getattr(objective.model, part).state_dict().items():
                state[f"{part}.{k}"] = v.detach().clone()
        print(f"train: the place token added: a fresh place head, its embedding at std {ours['place_embed_std']}")
    if "ego_motion" in diff:   # the output layer at zero: the checkpoint's policy to start with
        for k, v in objective.model.ego_embed.state_dict().items():
            state[f"ego_embed.{k}"] = v.detach().clone()
        print("train: ego-motion added to the frames' tokens, its embedding's output at zero")
    if "num_layers" in diff:
        fresh = objective.model.state_dict()
        for i in range(theirs["num_layers"], ours["num_layers"]):
            block = f"decoder.blocks.{i}."
            for k, v in fresh.items():
                if k.startswith(block):
                    identity = k[len(block):] in IDENTITY_ZEROS
                    state[k] = torch.zeros_like(v) if identity else v.detach().clone()
        print(f"train: {ours['num_layers'] - theirs['num_layers']} decoder layers added on top, starting as identity")
    objective.model.load_state_dict(state)
    if objective.target is not None:
        objective.target.load_state_dict(state)
    print(f"train: weights from {path}")


# ------------------------------------------------------------------------- logging
class MetricsLog:
    """CSV (always), TensorBoard (if installed), PNG loss curves (matplotlib)."""

    def __init__(self, run: Path, resume_step: int, tensorboard: bool):
        self.path = run / "metrics.csv"
        self.rows: list[dict] = []
        if self.path.exists():  # on resume keep only what happened before the checkpoint
            with self.path.open() as f:
                self.rows = [r for r in csv.DictReader(f) if int(r["step"]) <= resume_step]
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
                self.tb = SummaryWriter(str(run / "tensorboard"), purge_step=resume_step + 1)
            except ImportError:
                print("train: tensorboard is not installed; metrics go to CSV and PNG only")

    def add(self, row: dict) -> None:
        self.rows.append(row)
        if self.tb is not None:
            for k, v in row.items():
                if k != "step":
                    self.tb.add_scalar(k, float(v), int(row["step"]))

    def flush(self) -> None:
        keys = list(dict.fromkeys(k for r in self.rows for k in r))
        tmp = self.path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(self.rows)
        os.replace(tmp, self.path)
        if self.tb is not None:
            self.tb.flush()
        self.plot()

    def plot(self) -> None:
        if not self.rows:
            return
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        keys = [k for k in ("loss", "td_loss", "conservative_loss", "ce_loss", "aux_loss", "q_data_mean",
                            "bin_accuracy", "grounding_loss", "grounding_accuracy", "swap_grounding_accuracy",
                            "pass_loss", "pass_accuracy")
                if k in self.rows[-1]]
        fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 2.8), squeeze=False)
        steps = [int(r["step"]) for r in self.rows]
        for ax, k in zip(axes[0], keys):
            ax.plot(steps, [float(r.get(k, "nan") or "nan") for r in self.rows])
            ax.set_title(k)
            ax.set_xlabel("step")
        fig.tight_layout()
        fig.savefig(self.path.with_name("loss_curves.png"), dpi=90)
        plt.close(fig)


# ------------------------------------------------------------------------- main loop
def train(cfg: TrainConfig) -> Path:
    distributed = "RANK" in os.environ and int(os.environ.get("WORLD_SIZE", "1")) > 1
    if distributed:
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    rank, world = (dist.get_rank(), dist.get_world_size()) if distributed else (0, 1)
    if cfg.batch_size % world:
        raise SystemExit(f"train: --batch-size {cfg.batch_size} is not divisible by {world} processes")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if torch.cuda.is_available() else "cpu")
    if device.type == "cuda":
        torch.cuda.set_device(device)

    run = Path(cfg.out)
    model_cfg = GermConfig.from_preset(cfg.preset, cfg.model, **cfg.model_overrides)
    has_run = (run / "latest.json").exists()
    if has_run and not cfg.resume:
        raise SystemExit(f"train: {run} already holds a run; pass --resume to continue it or pick another --out")

    if cfg.swap_grounding_weight > 0 and cfg.grounding_weight <= 0:
        raise SystemExit("train: --swap-grounding-weight needs --grounding-weight > 0 (it trains the same head)")
    torch.manual_seed(cfg.seed)  # same initial weights on every rank
    model = GermModel(model_cfg).to(device)
    objective = TrainingObjective(model, cfg)
    if objective.target is not None:
        objective.target.to(device)
    opt = make_optimizer(objective, cfg)
    start = load_checkpoint(run, objective, opt) if has_run else 0
    if cfg.init and not has_run:
        init_weights(cfg.init, objective)
    if rank == 0:
        run.mkdir(parents=True, exist_ok=True)
        (run / "train_config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2))
        if start:
            print(f"train: resuming {run} at step {start}")
    if start >= cfg.steps:
        print(f"train: {run} is already at step {start} >= --steps {cfg.steps}")
        return run

    from .modules.text_encoder import TextEncoder
    text_encoder = TextEncoder(cfg.text_cache)
    dataset = build_dataset(cfg, model_cfg)
    warm_frozen_cache(model, dataset, cfg.progress and rank == 0, cfg.frozen_cache_file if rank == 0 else None)
    from .data.dataset import collate
    groups = dataset.family_per_sample() if cfg.balance_families else None
    sampler = StepBatchSampler(np.asarray(dataset.is_demo_mask(), bool), cfg.demo_ratio, cfg.batch_size,
                               cfg.seed, start, cfg.steps, rank, world, groups)
    loader = torch.utils.data.DataLoader(dataset, batch_sampler=sampler, num_workers=cfg.workers,
                                         collate_fn=collate, persistent_workers=False)
    net = objective
    if distributed:
        net = nn.parallel.DistributedDataParallel(objective, device_ids=[device.index] if device.type == "cuda" else None,
                                                  find_unused_parameters=model_cfg.use_moe)
    log = MetricsLog(run, start, cfg.tensorboard) if rank == 0 else None
    amp = torch.autocast("cuda", dtype=torch.bfloat16) if device.type == "cuda" else torch.autocast("cpu", enabled=False)
    bar = tqdm(total=cfg.steps, initial=start, desc=f"train {cfg.model}/{cfg.preset}", unit="step",
               disable=rank != 0 or not cfg.progress, dynamic_ncols=True)
    model.train()
    t_last, n_last = time.perf_counter(), 0
    step = start
    for step, batch in enumerate(loader, start=start):
        torch.manual_seed(cfg.seed * 1_000_003 + step * 7919 + rank)  # MoE gate noise, dropout
        for g in opt.param_groups:
            g["lr"] = lr_at(step, cfg) * g.get("lr_scale", 1.0)
        text = text_encoder.encode(batch["instruction"]).to(device)
        args = [batch[k].to(device) for k in ("images", "actions", "reward", "done", "mc_return")]
        images, actions, reward, done, mc = args
        places = batch["target_place"].to(device) if "target_place" in batch else None
        passes = batch["ball_pass"].to(device) if "ball_pass" in batch else None
        poses = batch["poses"].to(device) if "poses" in batch else None
        other_text = other_place = None
        if "other_instruction" in batch:   # no other object: the sample's own words, its label unknown
            other_text = text_encoder.encode([o or i for o, i in zip(batch["other_instruction"],
                                                                    batch["instruction"])]).to(device)
            other_place = batch["other_place"].to(device)
        with amp:
            weight = batch["weight"].to(device) if "weight" in batch else None
            loss, metrics = net(images, text, actions, reward, done, mc, places, batch["keyframe"].to(device),
                                batch["is_demo"].to(device), passes, poses, other_text, other_place, weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_([p for g in opt.param_groups for p in g["params"]], cfg.grad_clip)
        opt.step()
        objective.update_target()
        n_last += cfg.batch_size
        done_step = step + 1
        if rank == 0:
            bar.update(1)
            if done_step % cfg.log_every == 0 or done_step == cfg.steps:
                dt = time.perf_counter() - t_last
                row = {"step": done_step, "loss": f"{loss.item():.6f}", "lr": f"{lr_at(step, cfg):.3e}",
                       "grad_norm": f"{grad_norm.item():.4f}", "samples_per_s": f"{n_last / dt:.2f}"}
                row.update({k: f"{v.item():.6f}" for k, v in metrics.items()})
                log.add(row)
                bar.set_postfix(loss=f"{loss.item():.4f}", samples_s=f"{n_last / dt:.1f}")
                t_last, n_last = time.perf_counter(), 0
        if done_step % cfg.save_every == 0 or done_step == cfg.steps:
            if rank == 0:
                log.flush()  # metrics first: a kill in between leaves rows the resume discards
                save_checkpoint(run, done_step, objective, opt, cfg, cfg.keep_checkpoints)
            if distributed:
                dist.barrier()
    bar.close()
    if distributed:
        dist.destroy_process_group()
    if rank == 0:
        print(f"train: done at step {cfg.steps}; checkpoint {run / 'latest.json'}, metrics {run / 'metrics.csv'}, "
              f"curves {run / 'loss_curves.png'}")
    return run


# ------------------------------------------------------------------------- CLI
# TrainConfig fields that are plain --options of the same name.
_INT_OPTIONS = ("steps", "batch_size", "warmup_steps", "seed", "log_every", "save_every", "workers", "keep_checkpoints",
                "cache_episodes", "neighbour_bins")
_FLOAT_OPTIONS = ("lr", "encoder_lr_scale", "weight_decay", "gamma", "alpha", "target_tau", "aux_weight", "grounding_weight",
                  "swap_grounding_weight", "pass_weight", "keyframe_weight", "bc_weight", "grad_clip", "mc_mix")


def parse_args(argv: list[str] | None) -> TrainConfig:
    d = TrainConfig()
    p = argparse.ArgumentParser(prog="germ train", description="Train GeRM or a baseline from episode bags.")
    p.add_argument("--data", action="append", default=[], metavar="FOLDER[@FAMILY,...]",
                   help="bag folder (repeatable); @go_to,stop keeps only those task families of it")
    p.add_argument("--synthetic-episodes", type=int, default=0, help="train on N synthetic toy episodes instead")
    p.add_argument("--demo-ratio", type=float, default=d.demo_ratio,
                   help="fraction of demo samples per batch (paper 0.7569); negative = as stored")
    p.add_argument("--balance-families", action="store_true",
                   help="draw each task family equally often, not in proportion to its steps")
    p.add_argument("--mirror", nargs="?", const=",".join(MIRROR_FAMILIES), default="", metavar="FAMILY,...",
                   help="also train on the episodes of these families mirrored left-right "
                        f"(no list: {','.join(MIRROR_FAMILIES)}; distinguish's letters do not mirror)")
    p.add_argument("--mirror-in-view-only", action="store_true",
                   help="mirror only the steps whose current frame shows the target (not the search turns)")
    p.add_argument("--dagger-in-view-only", action="store_true",
                   help="learn DAgger bags' expert labels only on the steps whose current frame shows the "
                        "target (not the labeller's search turns)")
    p.add_argument("--model", choices=MODELS, default=d.model)
    p.add_argument("--preset", choices=PRESETS, default=d.preset)
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a model config field, e.g. --set d_model=64 (JSON values)")
    p.add_argument("--out", default=d.out)
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    p.add_argument("--init", default="", metavar="CKPT",
                   help="fine-tune: start from this run's / checkpoint's weights (new optimizer, step 0)")
    for name in _INT_OPTIONS:
        p.add_argument("--" + name.replace("_", "-"), type=int, default=getattr(d, name))
    for name in _FLOAT_OPTIONS:
        p.add_argument("--" + name.replace("_", "-"), type=float, default=getattr(d, name))
    p.add_argument("--td-loss", choices=TD_LOSSES, default=d.td_loss,
                   help="Q models' TD and conservative terms: mse (the paper's) or bce (sigmoid cross-entropy)")
    p.add_argument("--velocity-grid", action="store_true",
                   help="train on the data's vx / vy / wz snapped to steps of 0.1 m/s, 0.1 m/s, 0.15 rad/s")
    p.add_argument("--sidestep-keyframes", action="store_true",
                   help="with --keyframe-weight: also weigh the steps where a sidestep starts, ends or changes side")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--text-cache", default=None)
    p.add_argument("--frozen-cache", default=None, metavar="FILE",
                   help="share the frozen encoder features of these bags with other runs (safetensors)")
    p.add_argument("--no-mc-lower-bound", action="store_true")
    p.add_argument("--no-tensorboard", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    try:
        overrides = parse_overrides(a.set)
    except ValueError as exc:
        p.error(str(exc))
    if a.demo_ratio is not None and a.demo_ratio > 1.0:
        p.error("--demo-ratio must be <= 1")
    if a.steps < 1 or a.batch_size < 1 or a.cache_episodes < 1:
        p.error("--steps, --batch-size and --cache-episodes must be >= 1")
    try:
        model_cfg = GermConfig.from_preset(a.preset, a.model, **overrides)
    except (TypeError, ValueError) as exc:
        p.error(str(exc))
    if a.bc_weight < 0:
        p.error("--bc-weight must be >= 0")
    if not 0.0 < a.encoder_lr_scale <= 1.0:
        p.error("--encoder-lr-scale must be in (0, 1]")
    if a.sidestep_keyframes and a.keyframe_weight == 1.0:
        p.error("--sidestep-keyframes marks keyframes; give them a --keyframe-weight other than 1")
    mirror = [f.strip() for f in a.mirror.split(",") if f.strip()]
    if a.mirror_in_view_only and not mirror:
        p.error("--mirror-in-view-only needs --mirror")
    if [f for f in mirror if f not in FAMILIES]:
        p.error(f"--mirror: unknown task families {[f for f in mirror if f not in FAMILIES]}; "
                f"choose from {', '.join(FAMILIES)}")
    if a.neighbour_bins < 0:
        p.error("--neighbour-bins must be >= 0")
    if (a.td_loss != d.td_loss or a.neighbour_bins) and not model_cfg.use_q_learning:
        p.error(f"--td-loss and --neighbour-bins shape the Q models' loss; {a.model} imitates")
    if not 0.0 <= a.mc_mix <= 1.0:
        p.error("--mc-mix must be in [0, 1]")
    if a.mc_mix > 0 and not model_cfg.use_q_learning:
        p.error(f"--mc-mix shapes the Q models' targets; {a.model} imitates")
    if a.bc_weight > 0 and not model_cfg.use_q_learning:
        p.error(f"--bc-weight regularises the Q models; {a.model} already imitates")
    cfg = TrainConfig(
        data=a.data, synthetic_episodes=a.synthetic_episodes,
        demo_ratio=None if a.demo_ratio is not None and a.demo_ratio < 0 else a.demo_ratio,
        balance_families=a.balance_families, mirror=mirror, mirror_in_view_only=a.mirror_in_view_only,
        dagger_in_view_only=a.dagger_in_view_only,
        model=a.model, preset=a.preset, model_overrides=overrides, out=a.out,
        mc_lower_bound=not a.no_mc_lower_bound, td_loss=a.td_loss, threads=a.threads, text_cache=a.text_cache, frozen_cache_file=a.frozen_cache,
        tensorboard=not a.no_tensorboard, progress=not a.no_progress, resume=a.resume, init=a.init,
        velocity_grid=a.velocity_grid, sidestep_keyframes=a.sidestep_keyframes,
        **{k: getattr(a, k) for k in _INT_OPTIONS + _FLOAT_OPTIONS})
    return cfg


def main(argv: list[str] | None = None) -> int:
    train(parse_args(argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
