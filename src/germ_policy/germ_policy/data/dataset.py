"""Episode bags -> training samples (ROS-free, on rosbags).

``index_bags`` scans bag folders once and caches what it learned about each
bag (metadata, step count, whether it is sound) in ``<folder>/.germ_index.json``;
a bag whose files changed is re-validated, the rest is read from the cache.
Unfinished (``.partial``), truncated or corrupt bags are reported by name and
skipped; they never stop a training run.

``EpisodeDataset`` yields one sample per policy tick (one /high_level_command,
5 Hz), following the contract shared with the trainer:

    images      uint8 [history+1, H, W, 3]: frames of steps t-(history-1)s .. t-s, t, then t+s,
                s = history_stride (1: consecutive ticks); a step's frame = latest camera
                frame at or before its command; the first frame repeats before the start,
                the last at the end.  The last ``history`` frames are the state at t+s.
                With ``history_ticks`` (frames at t-k for each k, unevenly spaced):
                [2*history, H, W, 3], the state at t then the state at t+1 (the
                transition spans one tick, s = 1 below).
    instruction str
    actions     int64 [12]: the command of step t in 256 bins (action_tokenizer)
    reward      float32: the discounted episode reward gamma^(T-1-t) * R if the episode ends
                within the transition (t >= T-s), else 0.0; with s = 1: R on the last step
    done        float32: 1.0 if it ends there (t >= T-s)
    mc_return   float32: gamma^(T-1-t) * episode reward
    is_demo     bool: source == "demo"
    weight      float32: the sample's weight in the losses, 1.0; 0.0 for an expert-labelled step
                with the target out of view under ``dagger_in_view_only``
    episode     str, step int
    mirrored    bool: the sample is a recorded one mirrored left-right (``mirror_families``)
    target_place int64 [history] (with ``target_places=True``): the named target's place in
                each state frame, or -1 (data/grounding_labels.py)
    ball_pass   int64 (with ``target_places=True``): where the stop ball will pass the robot seen
                from the current frame, 1 left / 2 through / 3 right, or -1 (``ball_pass_sides``)
    other_instruction str, other_place int64 (with ``named_others=True``): the instruction naming
                another object of the scene instead of the target (one per step, in turn), and
                that object's place in the current frame; "" and -1 where there is none
                (``grounding_labels.named_others``; train.py's swap_grounding_weight)
    poses       float32 [len(images), 3] (with ``ego_motion=True``): the robot's odometry pose
                (x, y, yaw) at each of the images, the state's and the next state's
    keyframe    bool: the command starts or ends a turn on the spot (the previous step's
                did the opposite) and does not terminate: where the search for the target
                ends, the one step a policy that copies its own past motion gets wrong
                (train.py's keyframe_weight); with ``sidestep_keyframes=True`` also the steps
                where a sidestep starts, ends or changes side (stop's interception: the side
                the ball will pass is read from the frames at that one step)

A bag with expert labels (/expert_command, from ``collect --driver dagger``)
trains on those labels instead of the executed commands, and counts as a
demonstration of reward 1: the states are the policy's, the actions the
expert's, who succeeds from them (DAgger's relabelling).  The reward of the
executed commands does not belong to the labels, so it is not used; set
``expert_labels=False`` to train on what was executed, with its real reward.

With ``mirror_families`` (``train --mirror``) the episodes of those families are also read
mirrored left-right, as further samples after the recorded ones: frames flipped, vy and wz
negated, the grounding label's left and right swapped (data/mirror.py says why that is the
mirrored scene); ``mirrored`` says which a sample is.  With ``mirror_in_view_only`` a mirrored
draw is served as recorded unless the target is in view in its current frame (grounding label
left / centre / right): the expert searches by turning left, and a
mirrored search teaches the policy to search either way.

A root may name the families to take from it: ``bags/demo@go_to,stop`` (``split_root``),
e.g. to leave out the families of a folder recorded with an older expert.

``sample_weights`` (the trainer's) and ``mix_sampler`` draw demos and sub-optimal
samples at a fixed ratio (the paper: 75.69 % / 24.31 %); ``sample_weights`` can also
give every task family an equal share (``train --balance-families``).
"""
from __future__ import annotations

import json
import logging
import os
from collections import OrderedDict
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import torch
from torch.utils.data import Dataset, WeightedRandomSampler
from tqdm import tqdm

from germ_policy import action_tokenizer
from germ_policy.data import grounding_labels, mirror
from germ_policy.data.episode_bag import (
    PARTIAL_DIR, BagError, EpisodeBagReader, EpisodeMeta, list_episode_bags)
from germ_policy.policies.germ.configuration_germ import check_history_ticks
from low_level_ctrl import command_space as cs
from quard_sim.tasks.episode_trace import WALK_V, turning_on_the_spot
from quard_sim.tasks.vocabulary import FAMILIES

log = logging.getLogger(__name__)

INDEX_FILE = ".germ_index.json"
INDEX_VERSION = 1
PAPER_DEMO_RATIO = 0.7569  # GeRM: 75.69 % demonstrations, 24.31 % sub-optimal data


@dataclass
class DataConfig:
    """Everything that shapes the samples; the trainer passes its own values."""

    history: int = 6                 # frames of state (RT-1 / GeRM: 6), plus 1 next frame
    history_stride: int = 1          # ticks between them; a transition then spans that many
                                     # ticks (an n-step backup: the trainer discounts by gamma^s)
    history_ticks: tuple[int, ...] = ()  # instead: ticks back of each frame, oldest first, last 0
    gamma: float = 0.999             # discount of the Monte-Carlo return (the trainer's gamma)
    image_size: int | None = None    # square resize with OpenCV (INTER_AREA); None = as recorded
    cache_episodes: int | None = 64  # decoded episodes kept per process (LRU); None = all
    families: tuple[str, ...] | None = None  # keep only these task families
    sources: tuple[str, ...] | None = None   # keep only these sources (demo / auto / eval)
    expert_labels: bool = True       # bags with /expert_command: learn those labels, as demos
    target_places: bool = False      # add the grounding labels (reads /odom, regenerates the scene)
    ego_motion: bool = False         # add the robot's odometry pose at every window frame (reads /odom)
    mirror_families: tuple[str, ...] = ()  # also read these families' episodes mirrored (data/mirror.py)
    mirror_in_view_only: bool = False  # ... only where the target is in view (needs target_places); a
                                       # mirrored draw with it out of view is served as recorded
    named_others: bool = False       # add another object's instruction and place (needs target_places)
    dagger_in_view_only: bool = False  # expert-labelled (DAgger) steps weigh 0 unless the current frame
                                       # shows the target (needs target_places): out of view the labeller
                                       # searches, and its search turns taught the policy to spin
    sidestep_keyframes: bool = False  # keyframes also where a sidestep starts, ends or changes side
    progress: bool = True            # tqdm bar while (re)indexing

    def check(self) -> "DataConfig":
        if self.history < 1:
            raise ValueError(f"history must be >= 1, got {self.history}")
        if self.history_stride < 1:
            raise ValueError(f"history_stride must be >= 1, got {self.history_stride}")
        self.history_ticks = check_history_ticks(self.history_ticks, self.history, self.history_stride)
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if self.image_size is not None and self.image_size < 8:
            raise ValueError(f"image_size must be >= 8 or None, got {self.image_size}")
        if self.cache_episodes is not None and self.cache_episodes < 1:
            raise ValueError("cache_episodes must be >= 1 or None")
        self.mirror_families = tuple(self.mirror_families)
        if self.mirror_in_view_only and not self.target_places:
            raise ValueError("mirror_in_view_only needs target_places=True (the grounding labels say where it is)")
        if self.named_others and not self.target_places:
            raise ValueError("named_others needs target_places=True (they are grounding labels too)")
        if self.dagger_in_view_only and not self.target_places:
            raise ValueError("dagger_in_view_only needs target_places=True (the grounding labels say where it is)")
        bad = [f for f in self.mirror_families if f not in FAMILIES]
        if bad:
            raise ValueError(f"mirror_families: unknown task families {bad}; choose from {', '.join(FAMILIES)}")
        return self


# --------------------------------------------------------------------------- index
@dataclass
class BagEntry:
    """What the index knows about one bag directory."""

    path: str
    ok: bool
    error: str = ""
    meta: dict = field(default_factory=dict)   # EpisodeMeta as a dict
    steps: int = 0                             # policy ticks (commands)
    frames: int = 0                            # camera frames
    image_hw: tuple[int, int] = (0, 0)
    size_bytes: int = 0
    duration_s: float = 0.0
    reward: float = 0.0                        # from the final EpisodeStatus
    outcome: str = ""
    fingerprint: list = field(default_factory=list)
    expert_labels: bool = False                # has /expert_command (DAgger); older indexes lack it

    @property
    def name(self) -> str:
        return Path(self.path).name

    @property
    def episode(self) -> EpisodeMeta:
        return EpisodeMeta(**self.meta)


def split_root(root: str | Path) -> tuple[Path, tuple[str, ...] | None]:
    """``FOLDER@fam1,fam2`` -> (FOLDER, (fam1, fam2)); a plain folder -> (folder, None).

    An existing path is taken as it is, even if its name holds an ``@``."""
    text = str(root)
    if "@" not in text or Path(text).exists():
        return Path(text), None
    folder, _, fams = text.rpartition("@")
    families = tuple(f.strip() for f in fams.split(",") if f.strip())
    bad = [f for f in families if f not in FAMILIES]
    if bad or not families:
        raise ValueError(f"{text}: unknown task families {bad} after '@'; choose from {', '.join(FAMILIES)}")
    return Path(folder), families


def _fingerprint(bag: Path) -> list:
    """Changes whenever a file of the bag is rewritten, grown or truncated."""
    return sorted([f.name, f.stat().st_size, f.stat().st_mtime_ns] for f in bag.iterdir() if f.is_file())


def inspect_bag(bag: Path) -> BagEntry:
    """Validate one bag fully (metadata, storage, decodable frames and commands)."""
    bag = Path(bag)
    try:
        with EpisodeBagReader(bag) as r:
            steps = r.read_steps()
            return BagEntry(
                path=str(bag), ok=True, meta=asdict(r.meta), steps=len(steps.commands),
                frames=len(steps.frames), image_hw=tuple(steps.frames.shape[1:3]),
                size_bytes=r.size_bytes, duration_s=r.duration_s, reward=steps.reward,
                outcome=steps.outcome, fingerprint=_fingerprint(bag),
                expert_labels=steps.expert_commands is not None)
    except (BagError, OSError, ValueError) as exc:
        return BagEntry(path=str(bag), ok=False, error=str(exc), fingerprint=_fingerprint(bag))


def _load_cache(folder: Path) -> dict[str, dict]:
    path = folder / INDEX_FILE
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
        if data.get("version") != INDEX_VERSION:
            return {}
        return data["bags"]
    except (OSError, ValueError, KeyError, AttributeError) as exc:
        log.warning("index cache %s is unreadable (%s); rebuilding it", path, exc)
        return {}


def _save_cache(folder: Path, entries: dict[str, BagEntry]) -> None:
    """Write atomically: a reader or a kill never sees half an index."""
    path = folder / INDEX_FILE
    tmp = path.with_name(f"{INDEX_FILE}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps({"version": INDEX_VERSION, "bags": {k: asdict(v) for k, v in entries.items()}}))
        os.replace(tmp, path)
    except OSError as exc:  # a read-only dataset still works, just without the cache
        log.info("cannot write index cache %s: %s", path, exc)
        tmp.unlink(missing_ok=True)


def index_bags(roots: str | Path | Iterable[str | Path], progress: bool = True) -> list[BagEntry]:
    """Index every finished-looking bag under ``roots``; unfinished ones come back as not ok.

    Each root is a dataset folder (bags below it, cache kept in it) or one bag.
    """
    if isinstance(roots, (str, Path)):
        roots = [roots]
    out: list[BagEntry] = []
    for root in map(Path, roots):
        bags = list_episode_bags(root)
        is_single = (root / "metadata.yaml").is_file()
        cache = {} if is_single else _load_cache(root)
        entries: dict[str, BagEntry] = {}
        todo = []
        for bag in bags:
            key = str(bag.relative_to(root)) if not is_single else bag.name
            hit = cache.get(key)
            if hit is not None and hit.get("fingerprint") == _fingerprint(bag):
                hit = dict(hit, path=str(bag), image_hw=tuple(hit.get("image_hw", (0, 0))))
                entries[key] = BagEntry(**hit)
            else:
                todo.append((key, bag))
        for key, bag in tqdm(todo, desc=f"indexing {root.name}", unit="bag", disable=not progress or not todo):
            entries[key] = inspect_bag(bag)
        if todo and not is_single:
            _save_cache(root, entries)
        out.extend(entries[k] for k in sorted(entries))
        # Episodes still being written, or left by a killed writer.
        for partial in sorted(root.glob(f"**/{PARTIAL_DIR}/*")) if root.is_dir() else []:
            out.append(BagEntry(path=str(partial), ok=False, error="unfinished episode (.partial): writer still running or was killed"))
    return out


# --------------------------------------------------------------------------- samples
def mc_returns(num_steps: int, reward: float, gamma: float) -> np.ndarray:
    """Discounted return from every step of an episode whose only reward is on its last step."""
    return (reward * gamma ** np.arange(num_steps - 1, -1, -1, dtype=np.float64)).astype(np.float32)


def keyframes(commands: np.ndarray, sidesteps: bool = False) -> np.ndarray:
    """bool [T]: step t turns on the spot and step t-1 did not, or the other way round; not the
    terminate step (16 % of the expert's flips are its last alignment turn before it; weighted,
    they taught "terminate after a turn" and the policy stopped while still searching).
    With ``sidesteps``, also where the sidestep's side (vy beyond the walking threshold: left,
    right or none) differs from the step before."""
    c = np.asarray(commands)
    spin = turning_on_the_spot(c)
    flips = np.concatenate([[False], spin[1:] != spin[:-1]])
    if sidesteps:
        vy = c[:, cs.INDEX["vy"]]
        side = np.where(np.abs(vy) > WALK_V, np.sign(vy), 0.0)
        flips |= np.concatenate([[False], side[1:] != side[:-1]])
    terminate = c[:, action_tokenizer.TERMINATE] >= 0.5
    return flips & ~terminate


def step_frame_windows(num_steps: int, history: int, stride: int = 1) -> np.ndarray:
    """[T, history+1] step indices: t-(history-1)*stride .. t every ``stride`` (clamped at 0),
    then min(t+stride, T-1).  With the next frame appended, the window shifted by one is the
    state ``stride`` ticks later: one encoder pass gives both states of the transition."""
    t = np.arange(num_steps)[:, None]
    past = np.clip(t + stride * np.arange(-history + 1, 1)[None, :], 0, None)
    nxt = np.minimum(t + stride, num_steps - 1)
    return np.concatenate([past, nxt], axis=1)


def state_windows(num_steps: int, history: int, stride: int = 1, ticks=()) -> tuple[np.ndarray, int]:
    """Every step's frame window and the ticks its transition spans.  Without ``ticks``:
    ``step_frame_windows`` (state, then one next frame), spanning ``stride`` ticks.  With
    them: [T, 2*history], the frames t-k for each k in ``ticks`` then those of step t+1 (the
    window shifted by one frame is no state when the spacing is uneven), spanning one tick.
    Either way the first ``history`` are the state and the last ``history`` the next state."""
    if not ticks:
        return step_frame_windows(num_steps, history, stride), stride
    t, k = np.arange(num_steps)[:, None], np.asarray(ticks)[None, :]
    now = np.clip(t - k, 0, None)
    nxt = np.clip(t + 1 - k, 0, num_steps - 1)
    return np.concatenate([now, nxt], axis=1), 1


def transition_end(t: int, num_steps: int, mc_return: float, stride: int = 1) -> tuple[float, float]:
    """(reward, done) of the ``stride``-tick transition from step t.  The only reward is the
    episode's, on its last step: within the transition it is worth its discounted return,
    which is then the whole target; otherwise the target bootstraps from step t+stride."""
    done = t >= num_steps - stride
    return (float(mc_return) if done else 0.0), (1.0 if done else 0.0)


@dataclass
class _Decoded:
    step_frames: np.ndarray   # [T, H, W, 3] uint8: one frame per step
    actions: np.ndarray       # [T, 12] int64 bins
    mc_return: np.ndarray     # [T] float32 (the episode's reward, discounted to each step)
    keyframe: np.ndarray | None = None  # [T] bool, see the module docstring
    places: np.ndarray | None = None  # [T] int64 grounding labels of the step frames
    passes: np.ndarray | None = None  # [T] int64 stop-ball pass sides of the step frames
    mirrored_actions: np.ndarray | None = None  # [T, 12] bins of the mirrored commands
    poses: np.ndarray | None = None   # [T, 3] float32 odometry x, y, yaw at the step frames
    others: list | None = None        # [(instruction, places [T] int64)] of the scene's other nameable objects


class EpisodeDataset(Dataset):
    """Samples of every sound episode bag under ``roots`` (see the module docstring).

    ``skipped`` lists (bag name, reason) for every bag left out, also those
    that fail later while training (their samples are then taken from the
    next sound episode).
    """

    def __init__(self, roots: str | Path | Iterable[str | Path], config: DataConfig | None = None, **overrides: Any):
        self.cfg = replace(config or DataConfig(), **overrides).check()
        if isinstance(roots, (str, Path)):
            roots = [roots]
        entries = []
        for root in roots:
            folder, families = split_root(root)
            entries += [e for e in index_bags(folder, progress=self.cfg.progress)
                        if families is None or not e.ok or e.meta.get("family") in families]
        self.skipped: list[tuple[str, str]] = [(e.name, e.error) for e in entries if not e.ok]
        for name, why in self.skipped:
            log.warning("skipping bag %s: %s", name, why)
        keep = [e for e in entries if e.ok and e.steps > 0]
        if self.cfg.families is not None:
            keep = [e for e in keep if e.meta.get("family") in self.cfg.families]
        if self.cfg.sources is not None:
            keep = [e for e in keep if e.meta.get("source") in self.cfg.sources]
        if not keep:
            raise ValueError(f"no usable episode bags under {roots!r} ({len(self.skipped)} skipped)")
        self.episodes = keep
        # The recorded episodes, then the mirrored ones: (episode number, mirrored) per view.
        self.mirrored_episodes = [i for i, e in enumerate(keep) if e.meta.get("family") in self.cfg.mirror_families]
        self._views = [(i, False) for i in range(len(keep))] + [(i, True) for i in self.mirrored_episodes]
        self._mirrored_set = set(self.mirrored_episodes)
        self._offsets = np.cumsum([0] + [keep[i].steps for i, _ in self._views])
        self._cache: OrderedDict[int, _Decoded] = OrderedDict()
        self._bad: set[int] = set()

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def _locate_view(self, index: int) -> tuple[int, int]:
        if not 0 <= index < len(self):
            raise IndexError(f"sample {index} out of range [0, {len(self)})")
        v = int(np.searchsorted(self._offsets, index, side="right") - 1)
        return v, int(index - self._offsets[v])

    def locate(self, index: int) -> tuple[int, int]:
        """Sample index -> (episode number, step); ``is_mirrored`` tells the mirrored copies."""
        v, t = self._locate_view(index)
        return self._views[v][0], t

    def is_mirrored(self, index: int) -> bool:
        return self._views[self._locate_view(index)[0]][1]

    def _per_sample(self, per_episode: list) -> np.ndarray:
        return np.repeat(np.array([per_episode[i] for i, _ in self._views]),
                         [self.episodes[i].steps for i, _ in self._views])

    def _relabelled(self, entry: BagEntry) -> bool:
        return self.cfg.expert_labels and entry.expert_labels

    def _is_demo(self, entry: BagEntry) -> bool:
        return entry.meta.get("source") == "demo" or self._relabelled(entry)

    def is_demo_mask(self) -> np.ndarray:
        """Per sample: does it come from a demonstration (source == demo, or expert labels)?"""
        return self._per_sample([self._is_demo(e) for e in self.episodes])

    def family_per_sample(self) -> np.ndarray:
        """Per sample: the task family of its episode (str)."""
        return self._per_sample([str(e.meta.get("family", "")) for e in self.episodes])

    def episode_frames(self, ep: int, mirrored: bool = False) -> np.ndarray:
        """All step frames [T, H, W, 3] uint8 of episode ``ep`` (decoded once, then cached)."""
        frames = self._decode(ep).step_frames
        return np.ascontiguousarray(mirror.mirror_frames(frames)) if mirrored else frames

    def episode_places(self, ep: int) -> np.ndarray:
        """Grounding labels [T] int64 of episode ``ep``'s step frames (needs ``target_places=True``)."""
        if not self.cfg.target_places:
            raise ValueError("episode_places needs EpisodeDataset(..., target_places=True)")
        return self._decode(ep).places

    def _decode(self, ep: int) -> _Decoded:
        if ep in self._cache:
            self._cache.move_to_end(ep)
            return self._cache[ep]
        entry = self.episodes[ep]
        with EpisodeBagReader(entry.path) as r:
            steps = r.read_steps(odom=self.cfg.target_places or self.cfg.ego_motion)
        if len(steps.commands) != entry.steps:
            raise BagError(f"{entry.name}: has {len(steps.commands)} steps, the index says {entry.steps}")
        per_step = steps.frame_index_per_step()
        frames = steps.frames[per_step]
        places = passes = None
        if self.cfg.target_places:
            m = entry.episode
            places = grounding_labels.target_places(m.family, m.seed, m.instruction, steps.frame_t[per_step],
                                                    steps.odom_t, steps.odom_pose, steps.start_t)
            passes = grounding_labels.ball_pass_sides(m.family, m.seed, m.instruction, steps.frame_t[per_step],
                                                      steps.odom_t, steps.odom_pose, steps.start_t)
        others = None
        if self.cfg.named_others:
            others = [(text, grounding_labels.object_places(xy, steps.frame_t[per_step], steps.odom_t, steps.odom_pose))
                      for text, xy in grounding_labels.named_others(m.family, m.seed, m.instruction)]
        poses = None
        if self.cfg.ego_motion:
            if len(steps.odom_t) == 0:
                raise BagError(f"{entry.name}: no /odom messages, and ego_motion needs the robot's poses")
            xy, yaw = grounding_labels.poses_at(steps.frame_t[per_step], steps.odom_t, steps.odom_pose)
            poses = np.concatenate([xy, yaw[:, None]], axis=1).astype(np.float32)
        if self.cfg.image_size is not None and frames.shape[1:3] != (self.cfg.image_size,) * 2:
            import cv2  # only needed when resizing
            s = self.cfg.image_size
            frames = np.stack([cv2.resize(f, (s, s), interpolation=cv2.INTER_AREA) for f in frames])
        commands, reward = steps.commands, steps.reward
        if self._relabelled(entry):
            if steps.expert_commands is None:
                raise BagError(f"{entry.name}: the index says it has expert labels, the bag has none")
            commands, reward = steps.expert_commands, 1.0
        mirrored = None
        if ep in self._mirrored_set:
            mirrored = action_tokenizer.encode(mirror.mirror_commands(commands))
        dec = _Decoded(step_frames=frames, actions=action_tokenizer.encode(commands),
                       mc_return=mc_returns(len(commands), reward, self.cfg.gamma),
                       keyframe=keyframes(commands, self.cfg.sidestep_keyframes), places=places, passes=passes,
                       mirrored_actions=mirrored, poses=poses, others=others)
        self._cache[ep] = dec
        if self.cfg.cache_episodes is not None and len(self._cache) > self.cfg.cache_episodes:
            self._cache.popitem(last=False)
        return dec

    def __getitem__(self, index: int) -> dict[str, Any]:
        v, t = self._locate_view(int(index))
        for _ in range(len(self._views)):
            ep, mirrored = self._views[v]
            if ep not in self._bad:
                try:
                    return self._sample(ep, t, mirrored)
                except (BagError, OSError, ValueError) as exc:  # bag damaged after indexing
                    self._bad.add(ep)
                    self.skipped.append((self.episodes[ep].name, str(exc)))
                    log.warning("skipping bag %s from now on: %s", self.episodes[ep].name, exc)
            v = (v + 1) % len(self._views)  # stand-in: same step position, next episode
            t = min(t, self.episodes[self._views[v][0]].steps - 1)
        raise RuntimeError("every episode bag of the dataset failed to decode")

    def _sample(self, ep: int, t: int, mirrored: bool = False) -> dict[str, Any]:
        entry, dec = self.episodes[ep], self._decode(ep)
        T = len(dec.actions)
        windows, span = state_windows(T, self.cfg.history, self.cfg.history_stride, self.cfg.history_ticks)
        window = windows[t]
        reward, done = transition_end(t, T, dec.mc_return[t], span)
        images, actions = dec.step_frames[window], dec.actions[t]
        in_view = dec.places is None or dec.places[window[self.cfg.history - 1]] > 0
        weight = 0.0 if self.cfg.dagger_in_view_only and self._relabelled(entry) and not in_view else 1.0
        if mirrored and self.cfg.mirror_in_view_only and not in_view:
            mirrored = False   # the search turns one way while the target is out of view: keep it so
        if mirrored:
            images, actions = mirror.mirror_frames(images), dec.mirrored_actions[t]
        sample = {
            "images": torch.from_numpy(np.ascontiguousarray(images)),
            "instruction": entry.meta.get("instruction", ""),
            "actions": torch.from_numpy(actions.copy()),
            "reward": torch.tensor(reward, dtype=torch.float32),
            "done": torch.tensor(done, dtype=torch.float32),
            "mc_return": torch.tensor(dec.mc_return[t], dtype=torch.float32),
            "is_demo": self._is_demo(entry),
            "keyframe": bool(dec.keyframe[t]),
            "weight": torch.tensor(weight, dtype=torch.float32),   # of the sample in the losses
            "episode": entry.meta.get("episode_id", entry.name),
            "step": t,
            "mirrored": mirrored,
        }
        if dec.poses is not None:   # every window frame's: the state's and the next state's
            poses = dec.poses[window]
            sample["poses"] = torch.from_numpy(poses * np.float32([1, -1, -1]) if mirrored else poses.copy())
        if dec.places is not None:
            places = dec.places[window[:self.cfg.history]]
            sample["target_place"] = torch.from_numpy(mirror.mirror_places(places) if mirrored else places.copy())
            now = dec.passes[window[self.cfg.history - 1:self.cfg.history]]
            sample["ball_pass"] = torch.from_numpy(mirror.mirror_places(now) if mirrored else now.copy())[0]
        if dec.others is not None:
            text, place = "", np.full(1, grounding_labels.UNKNOWN, dtype=np.int64)
            if dec.others:   # the objects in turn along the episode: each named on some of its steps
                text, places = dec.others[t % len(dec.others)]
                place = places[window[self.cfg.history - 1:self.cfg.history]]
            sample["other_instruction"] = text
            sample["other_place"] = torch.from_numpy(mirror.mirror_places(place) if mirrored else place.copy())[0]
        return sample


def collate(batch: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack samples into a batch; strings become lists."""
    if not batch:
        raise ValueError("cannot collate an empty batch")
    out: dict[str, Any] = {}
    for key in batch[0]:
        vals = [b[key] for b in batch]
        if isinstance(vals[0], torch.Tensor):
            out[key] = torch.stack(vals)
        elif isinstance(vals[0], str):
            out[key] = vals
        elif isinstance(vals[0], bool):
            out[key] = torch.tensor(vals, dtype=torch.bool)
        else:
            out[key] = torch.tensor(vals)
    return out


def sample_weights(is_demo: np.ndarray, demo_ratio: float | None, groups: np.ndarray | None = None) -> np.ndarray:
    """Per-sample draw probability: ``demo_ratio`` of the mass on the demos, the rest on the
    sub-optimal samples; with ``groups`` (e.g. each sample's task family) every group gets an
    equal share of its side's mass, so a family with short episodes is drawn as often as one
    with long ones.  Uniform over the samples otherwise."""
    n_demo, n_sub = int(is_demo.sum()), int((~is_demo).sum())
    if demo_ratio is None or n_demo == 0 or n_sub == 0:
        if demo_ratio is not None:
            log.warning("%d demo / %d sub-optimal samples: demo ratio %.3f cannot be met; sampling uniformly",
                        n_demo, n_sub, demo_ratio)
        sides = [(np.ones(len(is_demo), bool), 1.0)]
    else:
        sides = [(is_demo, demo_ratio), (~is_demo, 1.0 - demo_ratio)]
    weights = np.zeros(len(is_demo))
    for side, mass in sides:
        cells = [side] if groups is None else [side & (groups == g) for g in np.unique(groups[side])]
        for cell in cells:
            weights[cell] = mass / len(cells) / cell.sum()
    return weights


def mix_sampler(dataset: EpisodeDataset, demo_ratio: float = PAPER_DEMO_RATIO,
                num_samples: int | None = None, seed: int = 0) -> WeightedRandomSampler:
    """Sample with replacement so that ``demo_ratio`` of the draws are demonstrations.

    Within each group every step is equally likely.  If the dataset has only
    one group, that group is drawn (with a warning).
    """
    if not 0.0 <= demo_ratio <= 1.0:
        raise ValueError(f"demo_ratio must be in [0, 1], got {demo_ratio}")
    demo = dataset.is_demo_mask()
    weights = sample_weights(demo, demo_ratio)
    gen = torch.Generator().manual_seed(seed)
    return WeightedRandomSampler(torch.as_tensor(weights, dtype=torch.double), num_samples or len(demo),
                                 replacement=True, generator=gen)
