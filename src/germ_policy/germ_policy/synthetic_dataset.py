"""A small synthetic episode dataset with exactly the training-sample contract of
``germ_policy.data.dataset.EpisodeDataset``, for tests and development without bags.

The toy task: "go to the <colour> <shape> <speed> with a <gait> gait".  A
coloured target (and a distractor of another colour) is drawn on a floor /
sky background at the bearing and distance the robot sees it; the expert
turns toward the target (wz from the bearing), walks at the speed word's
velocity with the gait word's phases and sets ``terminate`` on the step it
arrives.  The expert's command is a deterministic function of the last image
and the instruction, so a model can learn it; sub-optimal ("auto") episodes
add noise to the command and fail.

Items (dicts): images uint8 [history+1, H, W, 3], instruction str, actions
int64 [12], reward, done, mc_return (float32 scalars), is_demo bool, episode
str, step int.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from low_level_ctrl import command_space as cs

from . import action_tokenizer
from .data.dataset import collate  # noqa: F401  (re-exported: the same batches as the bag reader)
from .data.dataset import keyframes, mc_returns, state_windows, transition_end
from .policies.germ.configuration_germ import check_history_ticks

COLOURS = {"red": (220, 40, 40), "blue": (40, 70, 220), "green": (40, 180, 60), "yellow": (230, 210, 40)}
SHAPES = ("cube", "sphere")
SPEEDS = {"slowly": 0.4, "normally": 0.8, "quickly": 1.4}
FREQUENCY = {"slowly": 2.0, "normally": 2.5, "quickly": 3.0}
GAITS = {"trotting": "trot", "bounding": "bound", "pacing": "pace", "pronking": "pronk"}
DT = 0.2          # one policy tick at 5 Hz
FOV = math.radians(70)
REACH = 0.35      # m: the expert stops within this distance


def expert_command(bearing: float, distance: float, speed: str, gait: str) -> np.ndarray:
    vec = cs.STAND.copy()
    i = cs.INDEX
    vec[i["wz"]] = float(np.clip(2.0 * bearing, -1.5, 1.5))
    vec[i["vx"]] = SPEEDS[speed] * float(np.clip(distance, 0.0, 1.0)) * max(0.0, math.cos(bearing))
    vec[i["theta1"]:i["theta3"] + 1] = cs.GAITS[GAITS[gait]]
    vec[i["frequency"]] = FREQUENCY[speed]
    vec[i["terminate"]] = 1.0 if distance <= REACH else 0.0
    return cs.clamp(vec)


def render(size: tuple[int, int], objects: list[tuple[str, str, float, float]]) -> np.ndarray:
    """objects: (colour, shape, bearing rad, distance m) -> uint8 [H, W, 3] head-camera view."""
    h, w = size
    img = np.empty((h, w, 3), np.uint8)
    img[: h // 2] = (150, 190, 230)   # sky
    img[h // 2:] = (110, 100, 90)     # floor
    for colour, shape, bearing, dist in sorted(objects, key=lambda o: -o[3]):  # far first
        if abs(bearing) > FOV / 2 + 0.2:
            continue
        cx = int(w / 2 - bearing / (FOV / 2) * w / 2)
        r = int(np.clip(0.12 * w / max(dist, 0.2), 2, w // 2))
        cy = h // 2 + int(np.clip(0.25 * h / max(dist, 0.2), 0, h // 2 - 1))
        if shape == "sphere":
            cv2.circle(img, (cx, cy - r), r, COLOURS[colour], -1)
        else:
            cv2.rectangle(img, (cx - r, cy - 2 * r), (cx + r, cy), COLOURS[colour], -1)
    return img


class SyntheticEpisodeDataset(Dataset):
    """``num_episodes`` rendered toy episodes; every step of every episode is one item."""

    def __init__(self, num_episodes: int = 20, seed: int = 0, history: int = 6, gamma: float = 0.999,
                 image_size: tuple[int, int] = (128, 128), demo_fraction: float = 0.6, max_steps: int = 30,
                 history_stride: int = 1, history_ticks: tuple[int, ...] = ()):
        if num_episodes < 1 or history < 1 or history_stride < 1:
            raise ValueError("num_episodes, history and history_stride must be >= 1")
        self.history, self.stride, self.gamma = history, history_stride, gamma
        self.ticks = check_history_ticks(history_ticks, history, history_stride)
        rng = np.random.default_rng(seed)
        self.frames: list[np.ndarray] = []        # per episode [T, H, W, 3]
        self.actions: list[np.ndarray] = []       # per episode [T, 12] bins
        self.keyframe: list[np.ndarray] = []      # per episode [T] bool
        self.meta: list[dict] = []
        self.index: list[tuple[int, int]] = []    # item -> (episode, step)
        for e in range(num_episodes):
            demo = bool(rng.random() < demo_fraction)
            colour, other = rng.choice(list(COLOURS), size=2, replace=False)
            shape = str(rng.choice(SHAPES))
            speed, gait = str(rng.choice(list(SPEEDS))), str(rng.choice(list(GAITS)))
            bearing, dist = rng.uniform(-0.6, 0.6), rng.uniform(1.5, 3.0)
            o_bearing, o_dist = rng.uniform(-0.6, 0.6), rng.uniform(1.0, 3.5)
            frames, acts = [], []
            success = False
            for t in range(max_steps):
                frames.append(render(image_size, [(colour, shape, bearing, dist), (other, shape, o_bearing, o_dist)]))
                cmd = expert_command(bearing, dist, speed, gait)
                if not demo:  # a perturbed expert that never declares success
                    cmd = cs.clamp(cmd + rng.normal(0, 0.3, cs.DIM) * (cs.HIGH - cs.LOW) * 0.3)
                    cmd[cs.INDEX["terminate"]] = 0.0
                acts.append(action_tokenizer.encode(cmd))
                if cmd[cs.INDEX["terminate"]] >= 0.5:
                    success = True
                    break
                # Toy kinematics: turn, then walk along the new heading.
                wz, vx = cmd[cs.INDEX["wz"]], cmd[cs.INDEX["vx"]]
                bearing = bearing - wz * DT
                x, y = dist * math.cos(bearing) - vx * DT, dist * math.sin(bearing)
                dist, bearing = math.hypot(x, y), math.atan2(y, x)
                ox, oy = o_dist * math.cos(o_bearing - wz * DT) - vx * DT, o_dist * math.sin(o_bearing - wz * DT)
                o_dist, o_bearing = math.hypot(ox, oy), math.atan2(oy, ox)
            T = len(frames)
            mc = mc_returns(T, 1.0 if success else 0.0, gamma)
            self.frames.append(np.stack(frames))
            self.actions.append(np.stack(acts))
            self.keyframe.append(keyframes(action_tokenizer.decode(self.actions[-1])))
            self.meta.append(dict(id=f"synthetic_{seed}_{e:04d}", demo=demo, mc=mc,
                                  instruction=f"Go to the {colour} {shape} {speed} with a {gait} gait."))
            self.index.extend((e, t) for t in range(T))

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        e, t = self.index[i]
        frames, meta = self.frames[e], self.meta[e]
        T = len(frames)
        windows, span = state_windows(T, self.history, self.stride, self.ticks)  # the bags' contract
        idx = windows[t]
        reward, done = transition_end(t, T, meta["mc"][t], span)
        return {
            "images": torch.from_numpy(frames[idx]),
            "instruction": meta["instruction"],
            "actions": torch.from_numpy(self.actions[e][t].copy()),
            "reward": torch.tensor(reward, dtype=torch.float32),
            "done": torch.tensor(done, dtype=torch.float32),
            "mc_return": torch.tensor(meta["mc"][t], dtype=torch.float32),
            "is_demo": meta["demo"],
            "keyframe": bool(self.keyframe[e][t]),
            "episode": meta["id"],
            "step": t,
        }

    def is_demo_mask(self) -> np.ndarray:
        """Per sample: from a demonstration?  (same method as EpisodeDataset)"""
        return np.array([self.meta[e]["demo"] for e, _ in self.index])

    def episode_of(self, i: int) -> str:
        return self.meta[self.index[i][0]]["id"]
