"""The simulator's clockwork, without ROS: what sim_node does each physics step.

SimSession runs one task Episode at a time (quard_sim.tasks.episode; its
World is rebuilt per episode since each scene is a different MjSpec),
decides when camera, odometry, judging and status are due, and protects the
robot from a silent controller: joint targets older than
``joint_timeout_s`` of sim time are replaced by the stand pose.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from quard_sim.tasks.episode import Episode, EpisodeConfig, EpisodeReport
from quard_sim.world import World


@dataclass
class SimConfig:
    """Rates and safety limits of the simulator node (all times are sim time)."""
    image_size: tuple[int, int] = (128, 128)   # height, width of /camera/image_raw (as World)
    camera_hz: float = 10.0
    odom_hz: float = 100.0                     # /odom and /joint_states: the control rate (locomotion ticks on them)
    judge_hz: float = 5.0                      # success checks, at the policy rate
    status_hz: float = 1.0                     # /episode/status heartbeat
    physics_dt: float = 0.002
    joint_timeout_s: float = 0.25              # stale /joint_targets -> hold the stand pose
    lockstep_lag_s: float = 0.012              # wait for a controller lagging more than this (<= 0: never);
                                               # just over one control period: targets for the state of
                                               # time t then apply by t + 4 ms at the latest
    split: str = "seen"


@dataclass
class Due:
    """What the node should publish after this step."""
    image: bool = False
    odom: bool = False
    judged: bool = False     # the task state was just evaluated (publish /sim/task_state)
    status: bool = False     # heartbeat or a change of episode status


class _Every:
    """Fires once per ``period`` of sim time (phase kept, no drift)."""

    def __init__(self, hz: float):
        self.period = 1.0 / hz
        self.next = 0.0

    def __call__(self, t: float) -> bool:
        if t + 1e-9 < self.next:
            return False
        self.next += self.period * max(1, math.floor((t - self.next) / self.period) + 1)
        return True


@dataclass
class SimSession:
    cfg: SimConfig = field(default_factory=SimConfig)

    def __post_init__(self):
        self.episode = Episode(EpisodeConfig(image_size=self.cfg.image_size, physics_dt=self.cfg.physics_dt,
                                             policy_hz=self.cfg.judge_hz, split=self.cfg.split))
        self.world: World | None = None
        self.clock_offset = 0.0    # keeps /clock monotonic across episodes (each World starts at 0)
        self.terminate = False
        self.last_state = None
        # An empty arena until the first episode starts.
        self._empty: World | None = World(image_size=self.cfg.image_size, physics_dt=self.cfg.physics_dt)
        self._attach(self._empty, reset=True)

    # ------------------------------------------------------------ episodes
    def start(self, family: str = "", seed: int = 0, target: str = "", instruction: str = "",
              gait: str = "") -> EpisodeReport:
        """A new episode (like /sim/reset_episode); bad input raises ValueError, old episode kept."""
        self.episode.reset(family=family, seed=seed, target=target, instruction=instruction, gait=gait)
        self._attach(self.episode.world, reset=False)
        return self.episode.report

    @property
    def report(self) -> EpisodeReport:
        return self.episode.report

    @property
    def running(self) -> bool:
        return self.episode.scene is not None and self.world is self.episode.world and not self.report.done

    def _attach(self, world: World, reset: bool) -> None:
        if self._empty is not None and world is not self._empty:
            self._empty.close()   # episode worlds are closed by the Episode itself
            self._empty = None
        if self.world is not None:
            self.clock_offset += self.world.time - world.time
        self.world = world
        if reset:
            world.reset()
        self.t0 = world.time
        self.targets = World.STAND_Q.copy()
        self.targets_time = self.targets_stamp = -math.inf
        self.timed_out = True
        self.terminate = False
        self._cam, self._odom, self._judge, self._status = (
            _Every(h) for h in (self.cfg.camera_hz, self.cfg.odom_hz, self.cfg.judge_hz, self.cfg.status_hz))

    @property
    def time(self) -> float:
        """Session time (sim seconds since start-up, monotonic across episodes)."""
        return self.clock_offset + self.world.time

    # ------------------------------------------------------------ inputs
    def set_joint_targets(self, q, stamp: float | None = None) -> str | None:
        """Accept targets from the controller; returns an error string if unusable.

        ``stamp`` is the sim time the controller computed them at (its header
        stamp); it tells how far the controller lags behind the physics."""
        q = np.asarray(q, dtype=float)
        if q.shape != (12,):
            return f"joint targets must have 12 values, got {q.shape}"
        if not np.all(np.isfinite(q)):
            return "joint targets contain NaN/inf"
        self.targets = q
        self.targets_time = self.time
        self.targets_stamp = self.time if stamp is None else float(stamp)
        return None

    def controller_lagging(self) -> bool:
        """True while a controller is connected but its last targets are too old:
        the node then waits instead of stepping (lockstep), so a slow machine
        slows the simulation down rather than letting the robot fall."""
        return (self.cfg.lockstep_lag_s > 0 and not self.timed_out
                and self.time - self.targets_stamp > self.cfg.lockstep_lag_s)

    def set_terminate(self, flag: bool) -> None:
        """The driver's latest terminate field (the episode ends on it)."""
        self.terminate = bool(flag)

    # ------------------------------------------------------------ stepping
    def step(self) -> Due:
        """One physics step; returns which outputs are due at the new time."""
        w = self.world
        stale = self.time - self.targets_time > self.cfg.joint_timeout_s
        self.timed_out = stale
        w.set_joint_targets(World.STAND_Q if stale else self.targets)
        w.step()
        t = w.time - self.t0
        due = Due(image=self._cam(t), odom=self._odom(t), status=self._status(t))
        if self.running:
            self.episode.note_contacts()
            if self._judge(t):
                before = self.report.status
                self.last_state = self.episode.task_state(terminate=self.terminate)
                self.episode.update(self.last_state)
                due.judged = True
                due.status |= self.report.status != before
        return due

    def close(self) -> None:
        self.episode.close()
        if self._empty is not None:
            self._empty.close()
