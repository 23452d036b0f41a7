"""Episode: one task scene in a World plus its success check (ROS-free).

The same object is used by sim_node, the headless collector and the
evaluation, so an episode ends the same way everywhere:

    ep = Episode()
    scene = ep.reset("go_to", seed=3)            # or reset(instruction="Stop the red ball ...")
    ... every physics step or control tick:  ep.note_contacts()
    ... every policy tick:                    state = ep.task_state()
                                              report = ep.update(state, command12)
    report.status in RUNNING / SUCCESS / FAILURE / TIMEOUT, report.reward 1.0 or 0.0

``Episode.run(act)`` is the in-process loop (World + Locomotion + RobotLoop at
the 5 Hz policy rate) that the expert benchmark and the collector use.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Callable

import mujoco
import numpy as np

from low_level_ctrl import command_space as cs
from quard_sim.tasks import vocabulary as V
from quard_sim.tasks.instructions import parse
from quard_sim.tasks.scenes import Scene, SceneConfig, episode_scene, make_scene
from quard_sim.tasks.success import Outcome, Status, SuccessConfig, TaskCheck, TaskState

_ids = itertools.count()


@dataclass
class EpisodeConfig:
    image_size: tuple[int, int] = (128, 128)   # head camera (height, width)
    physics_dt: float = 0.002
    policy_hz: float = 5.0                     # SPEC default for /high_level_command
    split: str = "seen"                        # objects and phrasings drawn for new scenes
    end_on_terminate: bool = True              # terminate = 1 asks for the verdict (SuccessConfig.terminate_settle)
    scene: SceneConfig = field(default_factory=SceneConfig)
    success: SuccessConfig = field(default_factory=SuccessConfig)


@dataclass
class EpisodeReport:
    """What /episode/status carries (quard_msgs/EpisodeStatus fields)."""
    episode_id: str
    family: str
    instruction: str
    seed: int
    status: Status
    elapsed: float
    detail: str = ""

    @property
    def reward(self) -> float:
        return 1.0 if self.status == Status.SUCCESS else 0.0

    @property
    def done(self) -> bool:
        return self.status not in (Status.RUNNING, Status.IDLE)


@dataclass
class StepRecord:
    """One policy tick of Episode.run."""
    state: TaskState
    command: np.ndarray
    report: EpisodeReport


class Episode:
    def __init__(self, cfg: EpisodeConfig | None = None, world_factory: Callable | None = None):
        self.cfg = cfg or EpisodeConfig()
        if world_factory is None:
            from quard_sim.world import World
            world_factory = World
        self.world_factory = world_factory
        self.world = None
        self.scene: Scene | None = None
        self.check: TaskCheck | None = None
        self.family = ""
        self.report = EpisodeReport("", "", "", 0, Status.IDLE, 0.0, "no episode yet")

    # ------------------------------------------------------------------ lifecycle
    def reset(self, family: str = "", seed: int = 0, target: str = "", instruction: str = "",
              split: str | None = None, gait: str = "") -> Scene:
        """Start an episode, like /sim/reset_episode: ``instruction`` overrides family and
        target; an empty ``family`` keeps the current one; ``gait`` (a gait word, e.g.
        "trotting") replaces the drawn gait word.  Raises ValueError (or
        InstructionError) with a clear message on bad input; the old episode then stays."""
        split = split or self.cfg.split
        if instruction:
            spec = parse(instruction)
            scene = make_scene(spec.family, seed, split=spec.split, spec=spec, cfg=self.cfg.scene,
                               instruction=instruction)
        else:
            family = family or self.family
            if not family:
                raise ValueError(f"no task family given and none running; one of {', '.join(V.FAMILIES)}")
            scene = episode_scene(family, seed, split=split, target=target or None, gait=gait, cfg=self.cfg.scene)
        if self.world is not None:
            self.world.close()
        self.world = self.world_factory(add_objects=scene.add_to_spec, image_size=self.cfg.image_size,
                                        physics_dt=self.cfg.physics_dt)
        self.scene, self.family = scene, scene.family
        self.restart()
        return scene

    def restart(self) -> None:
        """Put robot and objects back to the scene's start (same scene, new episode id)."""
        w, scene = self.world, self.scene
        w.reset(scene.robot_start)
        scene.apply_initial_state(w.model, w.data)
        self.t0 = w.time
        self.check = TaskCheck(scene, self.cfg.success)
        self._touching: set[str] = set()
        m = w.model
        trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "trunk")
        self._robot_geom = m.body_rootid[m.geom_bodyid] == m.body_rootid[trunk]
        self._body_name = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, o.body): o.body for o in scene.objects}
        self._ball = None
        balls = scene.by_role("ball")
        if balls:
            bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, balls[0].body)
            self._ball = (bid, m.jnt_qposadr[m.body_jntadr[bid]], m.jnt_dofadr[m.body_jntadr[bid]])
        eid = f"{scene.family}-{scene.seed}-{next(_ids):04d}"
        self.report = EpisodeReport(eid, scene.family, scene.instruction, scene.seed, Status.RUNNING, 0.0)

    # ------------------------------------------------------------------ observing
    def note_contacts(self) -> None:
        """Remember which scene objects touch the robot now (call every step or control tick)."""
        d = self.world.data
        if d.ncon == 0:
            return
        geoms = d.contact.geom[:d.ncon]
        robot = self._robot_geom[geoms]
        bodies = self.world.model.geom_bodyid[geoms]
        for k in np.flatnonzero(robot[:, 0] ^ robot[:, 1]):       # exactly one side is the robot
            other = bodies[k, 1] if robot[k, 0] else bodies[k, 0]
            name = self._body_name.get(int(other))
            if name is not None:
                self._touching.add(name)

    def task_state(self, terminate: bool = False) -> TaskState:
        """The true state for the success check and the expert; drains the noted contacts."""
        w = self.world
        self.note_contacts()
        bs = w.base_state()
        st = TaskState(t=w.time - self.t0, base_xy=(float(bs.pos[0]), float(bs.pos[1])), yaw=bs.yaw,
                       speed=float(math.hypot(*bs.lin_vel_world[:2])), yaw_rate=float(bs.ang_vel_body[2]),
                       fallen=w.fallen(), touching=frozenset(self._touching), terminate=terminate)
        if self._ball is not None:
            _, qa, va = self._ball
            st.ball_xy = (float(w.data.qpos[qa]), float(w.data.qpos[qa + 1]))
            st.ball_vel = (float(w.data.qvel[va]), float(w.data.qvel[va + 1]))
        self._touching = set()
        return st

    def update(self, state: TaskState | None = None, command=None) -> EpisodeReport:
        """Judge ``state`` (default: now) with the command sent at it; sticky once done."""
        if self.scene is None:
            raise RuntimeError("Episode.update before reset")
        if self.report.done:
            return self.report
        state = state or self.task_state()
        if command is not None and self.cfg.end_on_terminate:
            state.terminate = bool(cs.validate(command)[cs.INDEX["terminate"]] >= 0.5)
        out: Outcome = self.check.update(state)
        self.report.status, self.report.detail, self.report.elapsed = out.status, out.detail, state.t
        return self.report

    # ------------------------------------------------------------------ in-process loop
    def run(self, act: Callable[[TaskState], np.ndarray], on_frame: Callable | None = None,
            on_tick: Callable[[StepRecord], None] | None = None, locomotion=None,
            control_hz: float = 100.0, camera_hz: float = 10.0, command_delay: float = 0.0) -> EpisodeReport:
        """Run the current episode to its end with ``act(state) -> command`` at the policy rate.

        ``command_delay`` (s of sim time, < one policy period) applies each command that much
        after the state it was decided on, the previous one (at first a stand) held meanwhile:
        a node graph's image-to-command latency, which the bags' in-process rollouts do not have."""
        from low_level_ctrl.locomotion import Locomotion
        from quard_sim.robot_loop import RobotLoop
        loop = RobotLoop(self.world, locomotion or Locomotion(), control_hz=control_hz, camera_hz=camera_hz)
        loop.reset()
        period = 1.0 / self.cfg.policy_hz
        if not 0.0 <= command_delay < period:
            raise ValueError(f"command_delay must be in [0, {period:g}) s, got {command_delay}")
        held = cs.stand()
        while True:
            state = self.task_state()
            cmd = cs.clamp(act(state))
            report = self.update(state, cmd)
            if on_tick is not None:
                on_tick(StepRecord(state, cmd, report))
            if report.done:
                return report
            for c, dt in ((held, command_delay), (cmd, period - command_delay)):
                if dt > 0:
                    loop.run(c, dt, on_frame=on_frame, on_control=lambda t: self.note_contacts(), stop_on_fall=True)
            held = cmd

    def close(self) -> None:
        if self.world is not None:
            self.world.close()
