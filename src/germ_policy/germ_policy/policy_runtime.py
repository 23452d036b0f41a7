"""What policy_node does, without ROS: image history, instruction, staleness, decisions.

The same object drives the policy in the ROS graph and in the in-process
evaluation, so both see the robot the same way:

* ``add_image`` decodes a camera frame (rgb8 / bgr8 / rgba8 / bgra8 / mono8),
  resizes it to the policy's input size, and refuses malformed data with a
  reason instead of raising;
* ``set_instruction`` starts a new task: the image history is cleared;
* ``decide(t)`` returns the 12-d command: a stand command when there is no
  instruction, no image, the newest image is older than ``stale_after``, or
  the episode has ended; otherwise the newest frame joins the history and
  GeRM decodes greedily on ``history`` of them, at the ticks its config names
  (``history_stride`` apart, or ``history_ticks``; ``FrameHistory``);
* ``frame_due(stamp)`` says whether a camera frame should be decided on at once: the
  first frame of each policy period (policy_node's ``decide_on_frames``).  Deciding on
  the frame as it arrives, not on a free-running timer, keeps the image-to-command
  latency to the decode itself: the bags were recorded with none, and 100 ms of it cost
  the committed checkpoint 14 points in-process (`germ eval --latency-ms`);
* a policy that reads ego-motion (``ego_motion``: the robot's odometry pose at each history
  frame) gets the pose last given by ``add_odometry`` when each frame came; without one, or
  with one older than ``stale_after``, it stands like with stale images;
* a decision with ``terminate = 1`` is the policy's claim that the task is done:
  from then on it stands with terminate set until the next instruction, rather
  than walking off again while the simulator takes its verdict.

The history holds one frame per recorded tick (``history_tick``, 0.2 s: the bags'
5 Hz), not every 10 Hz camera frame: that is what the dataset's samples are (step
frames at the same tick offsets), so training and run time see the same time span.
A policy deciding faster than it was recorded (``period`` 0.1 s) keeps a frame per
decision and reads the history's frames ``history_tick`` apart all the same: it reacts
sooner and sees what it was trained on (other rates: ``history_note``).  The first
frame is repeated until the history is full, as in training.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from low_level_ctrl import command_space as cs

from . import action_tokenizer

_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
_TO_RGB = {"bgr8": cv2.COLOR_BGR2RGB, "rgba8": cv2.COLOR_RGBA2RGB, "bgra8": cv2.COLOR_BGRA2RGB,
           "mono8": cv2.COLOR_GRAY2RGB}


class ImageError(ValueError):
    """A camera frame that cannot be used."""


def decode_image(width: int, height: int, encoding: str, step: int, data: bytes,
                 size: tuple[int, int] | None = None) -> np.ndarray:
    """A sensor_msgs/Image's fields -> RGB uint8 (H, W, 3), resized to ``size`` (H, W) if given."""
    if encoding not in _CHANNELS:
        raise ImageError(f"unsupported encoding {encoding!r} (use one of {', '.join(_CHANNELS)})")
    if width <= 0 or height <= 0:
        raise ImageError(f"empty image {width}x{height}")
    ch = _CHANNELS[encoding]
    if step < width * ch:
        raise ImageError(f"step {step} is smaller than width*channels {width * ch}")
    if len(data) < step * height:
        raise ImageError(f"truncated image: {len(data)} bytes, expected {step * height} ({width}x{height} {encoding})")
    rows = np.frombuffer(bytes(data[: step * height]), np.uint8).reshape(height, step)
    img = rows[:, : width * ch].reshape(height, width, ch)
    img = cv2.cvtColor(img, _TO_RGB[encoding]) if encoding in _TO_RGB else img.copy()
    if size is not None and img.shape[:2] != tuple(size):
        img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading (rad) of a ROS (x, y, z, w) orientation, as /odom carries it."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class FrameHistory:
    """The policy's image memory: one frame per policy tick; a state is the frames ``offsets``
    ticks back (oldest first, the last 0), as the dataset's windows (``state_windows``).
    Before the episode has that many ticks, its first frame stands in for the missing ones,
    as in training."""

    def __init__(self, offsets, every: int = 1):
        """``every``: decisions per recorded tick (the offsets count ticks; 2 at 10 Hz for 5 Hz bags)."""
        if int(every) != every or every < 1:
            raise ValueError(f"every must be a whole number >= 1, got {every}")
        self.offsets = tuple(int(k) * int(every) for k in offsets)
        if not self.offsets or min(self.offsets) < 0:
            raise ValueError(f"offsets must be ticks >= 0, got {list(self.offsets)}")
        self._ticks: deque[np.ndarray] = deque(maxlen=max(self.offsets) + 1)

    def clear(self) -> None:
        self._ticks.clear()

    def __len__(self) -> int:
        return len(self._ticks)

    def push(self, frame: np.ndarray) -> np.ndarray:
        """Add this tick's frame; the state to decide on, [history, H, W, 3] oldest first."""
        if not self._ticks:
            self._ticks.extend([frame] * self._ticks.maxlen)
        else:
            self._ticks.append(frame)
        newest = len(self._ticks) - 1
        return np.stack([self._ticks[newest - k] for k in self.offsets])

    @classmethod
    def of(cls, policy, every: int = 1) -> "FrameHistory":
        """The history a policy reads: its ``history_offsets``, else ``history`` consecutive ticks."""
        offsets = getattr(policy, "history_offsets", None)
        return cls(offsets if offsets is not None else range(policy.history - 1, -1, -1), every)


@dataclass
class RuntimeConfig:
    stale_after: float = 1.0        # s: older images make the robot stand
    period: float = 0.2             # s between decisions (1 / policy rate)
    history_tick: float = 0.2       # s between the history's frames: the rate the bags were recorded at
    image_size: tuple[int, int] = (128, 128)   # (H, W) the policy is fed


class PolicyRuntime:
    def __init__(self, policy, cfg: RuntimeConfig | None = None):
        """``policy`` has ``history`` (int), ``reset()`` and ``act(images, instruction) -> (bins, vec)``."""
        self.policy = policy
        self.cfg = cfg or RuntimeConfig()
        self.instruction = ""
        if self.cfg.period <= 0:
            raise ValueError(f"period must be > 0 s, got {self.cfg.period:g}")
        every = self.cfg.history_tick / self.cfg.period
        # A rate that is not a whole multiple of the bags' (a slow machine's 3 Hz) keeps one
        # frame per decision: the history then spans another time than in training (history_note).
        self.history_note = ""
        if abs(every - round(every)) > 1e-6 or round(every) < 1:
            span = self.cfg.period / self.cfg.history_tick
            self.history_note = (f"deciding every {self.cfg.period:g} s, not a whole fraction of the "
                                 f"{self.cfg.history_tick:g} s the policy was trained on: its image history "
                                 f"holds one frame per decision and spans {span:.2f}x the trained time")
            every = 1
        self.frames = FrameHistory.of(policy, round(every))
        self.ego_motion = bool(getattr(policy, "ego_motion", False))
        self.poses = FrameHistory.of(policy, round(every))   # the odometry pose at each history frame
        self.pose: np.ndarray | None = None                   # the newest odometry (x, y, yaw)
        self.pose_time: float | None = None
        self.latest_pose: np.ndarray | None = None            # the pose when the newest frame came
        self.latest: np.ndarray | None = None
        self.last_image_time: float | None = None
        self.episode_over = False
        self.terminated = False
        self.last_reason = "no instruction yet"
        self.next_frame_decision: float | None = None   # stamp from which a frame is decided on

    def set_instruction(self, text: str) -> str | None:
        text = (text or "").strip()
        if not text:
            return "empty instruction ignored"
        self.instruction = text
        self.frames.clear()
        self.poses.clear()
        self.latest = self.latest_pose = None
        self.last_image_time = None
        self.episode_over = False
        self.terminated = False
        self.next_frame_decision = None
        self.policy.reset()
        return None

    def end_episode(self) -> None:
        """The simulator says the episode ended: stand until a new instruction."""
        self.episode_over = True

    def add_image(self, width, height, encoding, step, data, t: float) -> str | None:
        try:
            img = decode_image(width, height, encoding, step, data, self.cfg.image_size)
        except ImageError as err:
            return str(err)
        self.add_frame(img, t)
        return None

    def frame_due(self, stamp: float) -> bool:
        """Is a frame stamped ``stamp`` the first of its policy period?  (Then it is decided
        on now.)  A quarter period of slack absorbs stamp jitter; with a 10 Hz camera and a
        5 Hz policy every second frame is due.  A clock that went back (a restarted
        simulator) starts the schedule again."""
        nxt, period = self.next_frame_decision, self.cfg.period
        if nxt is not None and nxt - 2 * period <= stamp < nxt - 0.25 * period:
            return False
        self.next_frame_decision = stamp + period
        return True

    def add_frame(self, rgb: np.ndarray, t: float) -> None:
        """The newest camera frame; it joins the history at the next decision."""
        self.latest = rgb
        self.latest_pose = self.pose
        self.last_image_time = t

    def add_odometry(self, x: float, y: float, yaw: float, t: float) -> str | None:
        """The robot's newest pose in the odometry frame; refused (with the reason) if not finite."""
        pose = np.array([x, y, yaw], dtype=np.float64)
        if not np.isfinite(pose).all():
            return f"odometry pose {pose.tolist()} is not finite"
        self.pose, self.pose_time = pose, t
        return None

    def decide(self, t: float, forced: dict[int, int] | None = None, feed_forced: bool = True) -> np.ndarray:
        """The command to publish at time ``t`` (sets ``last_reason`` when standing).
        ``forced`` {command dim: bin} (``germ eval --expert-dims``) goes to the policy's ``act``,
        which decodes the other dims on it; with ``feed_forced`` False the policy decodes every
        dim itself and the forced bins only replace its own in the command."""
        if not self.instruction:
            self.last_reason = "no instruction"
        elif self.episode_over:
            self.last_reason = "episode over"
        elif self.terminated:
            self.last_reason = "terminated"
            return cs.stand(terminate=True)
        elif self.last_image_time is None:
            self.last_reason = "no image yet"
        elif t - self.last_image_time > self.cfg.stale_after:
            self.last_reason = f"images stale ({t - self.last_image_time:.2f} s old)"
        elif self.ego_motion and (self.latest_pose is None or t - self.pose_time > self.cfg.stale_after):
            self.last_reason = "no odometry yet" if self.latest_pose is None else \
                f"odometry stale ({t - self.pose_time:.2f} s old)"
        else:
            self.last_reason = ""
            frames = self.frames.push(self.latest)
            extra = {"forced": forced} if forced and feed_forced else {}
            if self.ego_motion:
                bins, vec = self.policy.act(frames, self.instruction, poses=self.poses.push(self.latest_pose), **extra)
            else:
                bins, vec = self.policy.act(frames, self.instruction, **extra)
            if forced and not feed_forced:
                bins = np.array(bins, dtype=np.int64)
                bins[list(forced)] = list(forced.values())
                vec = action_tokenizer.decode(bins)
            vec = cs.clamp(vec)
            self.terminated = bool(vec[cs.INDEX["terminate"]] >= 0.5)
            return vec
        return cs.stand()
