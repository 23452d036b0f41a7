"""World: the simulated Go1 scene behind one small Python API (ROS-free).

Everything the simulator node, the expert demos, the data collector and the
evaluation need from MuJoCo goes through this class: reset, joint targets,
stepping, base state, cameras and contact checks for the task rules.
"""
from __future__ import annotations

import math
import os
import threading
from dataclasses import dataclass
from typing import Callable

import mujoco
import numpy as np

from quard_sim.robot_model import (
    FOOT_GEOMS, HOME_Q, JOINT_NAMES, ROBOT_VISUAL_GROUP, TRUNK_BODY, ModelConfig, build_model)

CAMERAS = ("head", "chase", "top")

_GL = threading.local()   # this thread's GL context, shared by its renderers


class SharedGLRenderer(mujoco.Renderer):
    """``mujoco.Renderer`` on a GL context shared by all of this thread's renderers.

    Why: each ``mujoco.Renderer`` makes its own GL context, and the first ``MjrContext``
    made in a fresh context costs ~0.5 s on the CPU's software GL (llvmpipe compiles its
    shaders per context; a second one in the same context ~0.1 s).  A new scene is a new
    model, so the evaluator and the collector paid that for every episode (~0.7 s each;
    an evaluation of 100 episodes 289 s instead of ~450, with the unused renders gone).
    Same pixels (a test compares them with ``mujoco.Renderer``'s).  Built on
    ``mujoco.Renderer``'s own attributes (mujoco is pinned); each render binds its own
    offscreen buffer first, since the context is shared.  World.render checks the size."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int, max_geom: int = 10000):
        ctx = getattr(_GL, "context", None)
        if ctx is None or _GL.pid != os.getpid():   # a forked worker makes its own (GL does not survive fork)
            from mujoco import gl_context
            ctx = _GL.context = gl_context.GLContext(model.vis.global_.offwidth, model.vis.global_.offheight)
            _GL.pid = os.getpid()
        self._gl_context = ctx    # shared: close() below frees only this renderer's MjrContext
        self._width, self._height, self._model = width, height, model
        self._scene = mujoco.MjvScene(model=model, maxgeom=max_geom)
        self._scene_option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        ctx.make_current()
        self._mjr_context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr_context)
        self._mjr_context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._depth_rendering = False
        self._segmentation_rendering = False

    def render(self, *, out: np.ndarray | None = None) -> np.ndarray:
        if self._mjr_context is None:
            raise RuntimeError("render cannot be called after close.")
        self._gl_context.make_current()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr_context)
        return super().render(out=out)

    def close(self) -> None:
        if getattr(self, "_mjr_context", None) is not None:
            self._gl_context.make_current()
            self._mjr_context.free()
        self._mjr_context = None


@dataclass
class BaseState:
    """The trunk's pose and velocity; quaternion is (w, x, y, z)."""
    pos: np.ndarray            # (3,) world, m
    quat: np.ndarray           # (4,) world orientation, wxyz
    rpy: np.ndarray            # (3,) roll, pitch, yaw (ZYX), rad
    lin_vel_world: np.ndarray  # (3,) m/s
    lin_vel_body: np.ndarray   # (3,) m/s, in the trunk frame
    ang_vel_body: np.ndarray   # (3,) rad/s, in the trunk frame

    @property
    def yaw(self) -> float:
        return float(self.rpy[2])


def quat_to_rpy(q: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (roll, pitch, yaw) of a wxyz quaternion."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


class World:
    """The Go1 in a MuJoCo scene.

    ``add_objects(spec)`` may add task objects to the MjSpec before it is
    compiled.  Joint order everywhere is ``JOINT_NAMES`` (FL, FR, RL, RR x
    hip, thigh, calf), the order of the actuators.
    """

    JOINT_NAMES = JOINT_NAMES
    STAND_Q = HOME_Q

    def __init__(self, add_objects: Callable[[mujoco.MjSpec], None] | None = None,
                 image_size: tuple[int, int] = (128, 128), physics_dt: float = 0.002,
                 cfg: ModelConfig | None = None):
        if physics_dt <= 0 or physics_dt > 0.01:
            raise ValueError(f"physics_dt must be in (0, 0.01] s, got {physics_dt}")
        self.image_size = self._check_size(image_size)
        self.cfg = cfg or ModelConfig(physics_dt=physics_dt)
        self.cfg.physics_dt = physics_dt
        self.model = build_model(add_objects, self.cfg)
        self.data = mujoco.MjData(self.model)
        m = self.model
        jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINT_NAMES]
        self._qadr = np.array([m.jnt_qposadr[j] for j in jids])
        self._vadr = np.array([m.jnt_dofadr[j] for j in jids])
        self._jrange = np.array([m.jnt_range[j] for j in jids])
        self._trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TRUNK_BODY)
        free = m.body_jntadr[self._trunk]
        self._base_q, self._base_v = m.jnt_qposadr[free], m.jnt_dofadr[free]
        self._robot_geoms = frozenset(
            g for g in range(m.ngeom) if self._is_robot_body(m.geom_bodyid[g]))
        self._foot_geoms = tuple(
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in FOOT_GEOMS)
        self._robot_qpos = self._robot_qpos_mask()
        self._kp0 = m.actuator_gainprm[:, 0].copy()
        self._kd0 = np.zeros(m.nu)
        # One renderer per image size, for RGB and segmentation alike: each costs ~0.1-0.2 s to
        # create (the model's upload; SharedGLRenderer), and an evaluation episode builds a new world.
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._head_opt = mujoco.MjvOption()
        self._head_opt.geomgroup[ROBOT_VISUAL_GROUP] = 0   # the head camera must not see the robot
        self._chase = mujoco.MjvCamera()
        self._chase.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._stand_height = self._standing_height()
        self.reset()

    # ------------------------------------------------------------------ setup
    @staticmethod
    def _check_size(size) -> tuple[int, int]:
        try:
            h, w = (int(v) for v in size)
        except (TypeError, ValueError) as err:
            raise ValueError(f"image size must be (height, width), got {size!r}") from err
        if not (8 <= h <= 2048 and 8 <= w <= 2048):
            raise ValueError(f"image size must be within 8..2048 px, got {size!r}")
        return h, w

    def _is_robot_body(self, body: int) -> bool:
        while body > 0:
            if body == self._trunk:
                return True
            body = self.model.body_parentid[body]
        return False

    def _robot_qpos_mask(self) -> np.ndarray:
        mask = np.zeros(self.model.nq, bool)
        mask[self._base_q:self._base_q + 7] = True
        mask[self._qadr] = True
        return mask

    def _standing_height(self) -> float:
        """Trunk height at which the home pose's feet just touch the floor."""
        d = mujoco.MjData(self.model)
        d.qpos[self._base_q:self._base_q + 7] = (0, 0, 0, 1, 0, 0, 0)
        d.qpos[self._qadr] = HOME_Q
        mujoco.mj_kinematics(self.model, d)
        g = self._foot_geoms[0]
        return float(-d.geom_xpos[g][2] + self.model.geom_size[g][0])

    # ------------------------------------------------------------------ physics
    def reset(self, base_xy_yaw: tuple[float, float, float] = (0.0, 0.0, 0.0),
              settle: bool = True) -> None:
        """Put the robot standing at (x, y, yaw); scene objects go back to their initial pose.

        ``settle`` lets the legs take the weight for 0.5 s with everything else
        frozen, then resets the clock to 0, so an episode starts from rest.
        """
        x, y, yaw = (float(v) for v in base_xy_yaw)
        if not all(map(math.isfinite, (x, y, yaw))):
            raise ValueError(f"reset pose must be finite, got {base_xy_yaw!r}")
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._base_q:self._base_q + 3] = (x, y, self._stand_height + 0.002)
        d.qpos[self._base_q + 3:self._base_q + 7] = yaw_quat(yaw)
        d.qpos[self._qadr] = HOME_Q
        self.set_gains(None, None)
        d.ctrl[:] = HOME_Q
        if settle:
            others_q = d.qpos[~self._robot_qpos].copy()
            for _ in range(int(0.5 / m.opt.timestep)):
                mujoco.mj_step(m, d)
                d.qpos[~self._robot_qpos] = others_q       # objects stay put while settling
                d.qvel[self._nonrobot_dofs()] = 0.0
            d.time = 0.0
        mujoco.mj_forward(m, d)

    def _nonrobot_dofs(self) -> np.ndarray:
        if not hasattr(self, "_other_dofs"):
            robot = np.zeros(self.model.nv, bool)
            robot[self._base_v:self._base_v + 6] = True
            robot[self._vadr] = True
            self._other_dofs = ~robot
        return self._other_dofs

    @property
    def time(self) -> float:
        """Simulated seconds since reset."""
        return float(self.data.time)

    @property
    def dt(self) -> float:
        return float(self.model.opt.timestep)

    def set_joint_targets(self, q: np.ndarray) -> None:
        """Position targets (rad, JOINT_NAMES order), clipped to the joint ranges."""
        q = np.asarray(q, dtype=float)
        if q.shape != (12,):
            raise ValueError(f"joint targets must have shape (12,), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError("joint targets must be finite")
        self.data.ctrl[:] = np.clip(q, self._jrange[:, 0], self._jrange[:, 1])

    def set_gains(self, kp: np.ndarray | None, kd: np.ndarray | None) -> None:
        """Per-joint servo stiffness (Nm/rad) and damping (Nms/rad); None = model default."""
        m = self.model
        kp = self._kp0 if kp is None or len(kp) == 0 else np.broadcast_to(np.asarray(kp, float), (12,))
        kd = self._kd0 if kd is None or len(kd) == 0 else np.broadcast_to(np.asarray(kd, float), (12,))
        if np.any(~np.isfinite(kp)) or np.any(kp < 0) or np.any(~np.isfinite(kd)) or np.any(kd < 0):
            raise ValueError("kp and kd must be finite and >= 0")
        m.actuator_gainprm[:, 0] = kp
        m.actuator_biasprm[:, 1] = -kp
        m.actuator_biasprm[:, 2] = -kd

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of ``dt``."""
        for _ in range(int(n)):
            mujoco.mj_step(self.model, self.data)

    # ------------------------------------------------------------------ state
    def base_state(self) -> BaseState:
        d = self.data
        pos = d.qpos[self._base_q:self._base_q + 3].copy()
        quat = d.qpos[self._base_q + 3:self._base_q + 7].copy()
        quat /= np.linalg.norm(quat)
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, quat)
        rot = rot.reshape(3, 3)
        v_world = d.qvel[self._base_v:self._base_v + 3].copy()   # free joint: world frame
        w_body = d.qvel[self._base_v + 3:self._base_v + 6].copy()  # free joint: body frame
        return BaseState(pos=pos, quat=quat, rpy=quat_to_rpy(quat), lin_vel_world=v_world,
                         lin_vel_body=rot.T @ v_world, ang_vel_body=w_body)

    def joint_pos(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    def joint_vel(self) -> np.ndarray:
        return self.data.qvel[self._vadr].copy()

    def fallen(self) -> bool:
        """True when the trunk is low or tilted past ~60 degrees."""
        rot = self.data.xmat[self._trunk].reshape(3, 3)
        return bool(self.data.xpos[self._trunk][2] < 0.12 or rot[2, 2] < 0.5)

    def foot_contacts(self) -> np.ndarray:
        """(4,) bool, FL FR RL RR foot touching anything."""
        out = np.zeros(4, bool)
        d = self.data
        for c in d.contact[:d.ncon]:
            for i, g in enumerate(self._foot_geoms):
                if c.geom1 == g or c.geom2 == g:
                    out[i] = True
        return out

    # ------------------------------------------------------------------ task helpers
    def body_xy(self, name: str) -> np.ndarray:
        """World (x, y) of a body by name."""
        bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if bid < 0:
            raise KeyError(f"no body named {name!r}")
        return self.data.xpos[bid][:2].copy()

    def _geom_set(self, name: str) -> frozenset[int]:
        """Geoms meant by a name: 'robot', a geom name, or every geom of a body."""
        if name == "robot":
            return self._robot_geoms
        m = self.model
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        if gid >= 0:
            return frozenset([gid])
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        if bid >= 0:
            return frozenset(g for g in range(m.ngeom) if m.geom_bodyid[g] == bid)
        raise KeyError(f"no geom or body named {name!r}")

    def geom_contact(self, name_a: str, name_b: str) -> bool:
        """True if any geom of ``name_a`` touches any of ``name_b`` right now.

        A name is a geom name, a body name (all its geoms) or ``"robot"``.
        """
        a, b = self._geom_set(name_a), self._geom_set(name_b)
        d = self.data
        for c in d.contact[:d.ncon]:
            if (c.geom1 in a and c.geom2 in b) or (c.geom1 in b and c.geom2 in a):
                return True
        return False

    # ------------------------------------------------------------------ cameras
    def render(self, camera: str = "head", size: tuple[int, int] | None = None) -> np.ndarray:
        """An RGB image (H, W, 3) uint8 from 'head', 'chase' or 'top'."""
        if camera not in CAMERAS:
            raise ValueError(f"camera must be one of {CAMERAS}, got {camera!r}")
        h, w = self.image_size if size is None else self._check_size(size)
        max_w, max_h = self.model.vis.global_.offwidth, self.model.vis.global_.offheight
        if w > max_w or h > max_h:
            raise ValueError(f"render size {h}x{w} exceeds the offscreen buffer {max_h}x{max_w}")
        r = self._renderer(h, w)
        if camera == "head":
            r.update_scene(self.data, camera="head", scene_option=self._head_opt)
        elif camera == "top":
            r.update_scene(self.data, camera="top")
        else:
            bs = self.base_state()
            cam = self._chase
            cam.lookat[:] = (bs.pos[0], bs.pos[1], 0.25)
            cam.distance, cam.elevation = 2.2, -20.0
            cam.azimuth = math.degrees(bs.yaw)          # MuJoCo azimuth: looking along +x at 0
            r.update_scene(self.data, camera=cam)
        return r.render()

    def _renderer(self, h: int, w: int) -> mujoco.Renderer:
        r = self._renderers.get((h, w))
        if r is None:
            r = self._renderers[(h, w)] = SharedGLRenderer(self.model, h, w)
        return r

    def head_segmentation(self) -> np.ndarray:
        """[H, W] int: the geom each head-camera pixel shows (its id), -1 where none is (the sky)."""
        r = self._renderer(*self.image_size)
        r.update_scene(self.data, camera="head", scene_option=self._head_opt)
        r.enable_segmentation_rendering()   # for this render only (render restores the scene's flags)
        try:
            seg = r.render()
        finally:
            r.disable_segmentation_rendering()
        ids, kinds = seg[..., 0], seg[..., 1]
        # int(): comparing an array with the pybind enum goes element by element in Python (~300x slower).
        return np.where(kinds == int(mujoco.mjtObj.mjOBJ_GEOM), ids, -1).astype(np.int64)

    def head_pixels_of(self, name: str) -> int:
        """How many head-camera pixels show ``name`` (a geom, or every geom of a body) with
        everything in front of it drawn: a segmentation render, so occluded parts do not count."""
        geoms = np.fromiter(self._geom_set(name), dtype=np.int64)
        return int(np.isin(self.head_segmentation(), geoms).sum())

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
