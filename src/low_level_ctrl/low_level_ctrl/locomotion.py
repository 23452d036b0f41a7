"""Locomotion: the safe front of the gait controller (ROS-free).

Used by locomotion_node and by every in-process loop.  It keeps the last
good command and when it arrived (sim time), and

* clamps every field to command_space's safe range;
* rejects NaN / inf / wrong-size commands: the robot keeps its last good
  command (or stands) and ``set_command`` returns the reason as a string;
* treats a command older than ``stale_after`` seconds as gone: velocities
  ramp to zero (the controller's acceleration limit) and the robot stands,
  keeping its posture fields;
* treats ``terminate = 1`` as "the task is done": the robot stands the same way,
  so the verdict is taken on a robot at rest whoever drives it.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from low_level_ctrl import command_space as cs
from low_level_ctrl.gait_controller import GaitController, GaitControllerConfig

log = logging.getLogger(__name__)


@dataclass
class LocomotionConfig:
    stale_after: float = 0.5       # s of sim time without a command -> stand


class Locomotion:
    """Holds the current command and turns robot state into joint targets."""

    def __init__(self, cfg: LocomotionConfig | None = None,
                 controller: GaitController | None = None,
                 controller_cfg: GaitControllerConfig | None = None):
        self.cfg = cfg or LocomotionConfig()
        self.controller = controller or GaitController(controller_cfg)
        self.episode_id = ""
        self.reset()

    def reset(self) -> None:
        self.controller.reset()
        self.command = cs.STAND.copy()      # last good command, clamped
        self.command_time: float | None = None
        self.last_error: str | None = None

    def start_episode(self, episode_id: str, start_time: float | None = None) -> bool:
        """The simulator started episode ``episode_id`` (the robot was put back at its start)
        at sim time ``start_time``: forget the controller's state, as the in-process loop starts
        each episode with a new controller.  Its integrators and gait phase from the last
        episode (wound up after a fall, say) would otherwise act on the new robot.  A command
        received at or after ``start_time`` is the new episode's (the driver's first command can
        overtake the status message on its way) and is kept.  True if it was a new episode."""
        if not episode_id or episode_id == self.episode_id:
            return False
        self.episode_id = episode_id
        command, command_time = self.command, self.command_time
        self.reset()
        if start_time is not None and command_time is not None and command_time >= start_time:
            self.command, self.command_time = command, command_time
        return True

    def set_command(self, vec, t: float) -> str | None:
        """Take a new 12-d command received at sim time ``t``; returns an error reason or None."""
        try:
            cmd = cs.clamp(vec)
        except (cs.InvalidCommand, TypeError, ValueError) as err:
            self.last_error = f"command rejected: {err}"
            log.warning(self.last_error)
            return self.last_error
        self.command = cmd
        self.command_time = float(t)
        self.last_error = None
        return None

    def active_command(self, t: float) -> np.ndarray:
        """The command the controller follows at time ``t`` (a stand once stale or terminated)."""
        if self.command_time is None or t - self.command_time > self.cfg.stale_after:
            return cs.stand(self.command)
        if self.command[cs.INDEX["terminate"]] >= 0.5:
            return cs.stand(self.command, terminate=True)
        return self.command

    def is_stale(self, t: float) -> bool:
        return self.command_time is None or t - self.command_time > self.cfg.stale_after

    def step(self, base_state, q: np.ndarray, dq: np.ndarray, t: float) -> np.ndarray:
        """Joint position targets (12) for the robot state at sim time ``t``."""
        return self.controller.compute(self.active_command(t), base_state, q, dq, t)
