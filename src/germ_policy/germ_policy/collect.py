"""`germ collect`: headless episode collection into rosbag2, as fast as the CPUs allow.

Runs simulator + locomotion + a driver in-process (no ROS graph) in several
worker processes and writes one episode bag per episode through
``data.episode_bag.EpisodeBagWriter``, the same format recorder_node writes
from the live graph.  Drivers:

* ``expert``    - the privileged expert (quard_sim.tasks.expert): demonstrations
* ``perturbed`` - the expert with command noise, a late reaction (its commands
                  arrive a few ticks late) and now and then a wrong target for a
                  while: sub-optimal episodes, labelled by the success checks
* ``policy``    - a trained checkpoint (``--policy CKPT``): auto-collected data
* ``dagger``    - the checkpoint drives (the expert with chance ``--beta`` per tick)
                  and the expert's command for every visited state goes to the
                  bag's /expert_command: DAgger data (training learns those labels)
* ``dart``      - the expert drives, but what is executed drifts (correlated noise)
                  and lags a tick or two; the expert's clean command for every
                  visited state goes to /expert_command: DART data (Laskey et al.
                  2017), corrections from near-expert states without a policy

Episode ``i`` of a collection has seed ``--seed + i`` and family
``families[i % len(families)]``, so a run is reproducible and ``--shard I/N``
(episodes with ``i % N == I``) splits it across machines; ``--drop-families F``
leaves F's episodes out and keeps the others exactly as the whole plan has them
(a dataset whose F episodes a training run would filter out anyway).  Finished bags are
skipped, so re-running a killed collection resumes it.  An expert episode
that fails is stored with source ``auto``: it is no demonstration.

    germ collect --driver expert --episodes 100 --workers 2 --out bags/demo
    germ collect --driver perturbed --episodes 40 --out bags/auto --seed 100000
    germ collect --driver dagger --policy runs/rt1 --episodes 100 --out bags/dagger --seed 700000
    germ collect --driver dart --episodes 500 --out bags/dart --seed 800000
"""
from __future__ import annotations

import argparse
import collections
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from germ_policy.data import episode_bag as eb
from germ_policy.policy_runtime import FrameHistory
from low_level_ctrl import command_space as cs

DRIVERS = ("expert", "perturbed", "policy", "dagger", "dart")


@dataclass
class PerturbConfig:
    """How the perturbed expert goes wrong (every draw is seeded by the episode)."""

    noise: tuple[float, float, float] = (0.15, 0.10, 0.35)  # std of vx, vy (m/s), wz (rad/s) noise per tick
    max_delay_ticks: int = 3           # commands arrive 0..3 policy ticks (0..0.6 s) late
    p_wrong_target: float = 0.35       # chance per episode to head for another object for a while
    wrong_target_s: tuple[float, float] = (2.0, 6.0)  # for this long, starting in the first 40 %


DART_FIELDS = ("vx", "vy", "wz")    # the command fields DartConfig.noise drifts, in its order


@dataclass
class DartConfig:
    """The disturbance DART injects into the expert's executed commands."""

    noise: tuple[float, float, float] = (0.12, 0.08, 0.35)  # stationary std of vx, vy (m/s), wz (rad/s)
    # AR(1) noise with this time constant: a drift the expert has to correct.  White noise
    # at 5 Hz is averaged away by the legs and leaves the robot on the expert's path.
    correlation_s: float = 1.0
    max_delay_ticks: int = 2           # executed 0..2 policy ticks late: a learner's late reaction


@dataclass
class CollectConfig:
    """One collection run; every field is a command-line option."""

    families: tuple[str, ...] = ("go_to", "go_avoid", "stop", "distinguish", "go_through")
    drop_families: tuple[str, ...] = ()  # planned episodes of these families are not collected
    episodes: int = 10                 # in the whole collection (all shards)
    workers: int = 2                   # processes; 1 = in this process
    seed: int = 0                      # episode i uses seed + i
    shard: tuple[int, int] = (0, 1)    # this machine collects episodes with i % N == I
    driver: str = "expert"
    policy: str = ""                   # checkpoint for driver=policy / dagger
    beta: float = 0.25                 # dagger: chance per tick that the expert's command is executed
    label_memory_s: float = 1.2        # dagger: the labelling expert forgets a target out of view this
                                       # long (the policy's 6-tick image history); 0 = fully privileged
    watch_target_deg: float = 0.0      # > 0: the expert crab-walks facing its target when its path
                                       # turns at most this far from it (ExpertConfig.watch_target)
    stop_track_gain: float = 0.0       # > 0: stop tracks the ball's sideways offset (ExpertConfig.stop_track_gain)
    stop_look_s: float = 0.0           # > 0: stop looks at the found ball this long first (ExpertConfig.stop_look)
    stop_look_hold: bool = False       # ... holding its heading once it faces it (ExpertConfig.stop_look_hold)
    stop_bang_bang: float = 0.0        # > 0: stop steps at one speed per axis (ExpertConfig.stop_bang_bang)
    avoid_margin: float = 0.0          # m more room round go_avoid's obstacle (ExpertConfig.avoid_margin)
    avoid_side: str = ""               # left | right: go_avoid passes its obstacle on this side (ExpertConfig.avoid_side)
    obstacle_height: float = 0.35      # m, go_avoid's obstacle (SceneConfig.obstacle_height; the camera is at ~0.30)
    out: Path = Path("bags/demo")
    source: str = ""                   # demo | auto; "" = demo for the expert, auto otherwise
    image_size: int = 128              # square head-camera frames
    split: str = "seen"                # objects / phrasings: seen | held_out
    policy_hz: float = 5.0             # SPEC: /high_level_command rate
    camera_hz: float = 10.0            # SPEC: /camera/image_raw rate
    odom_hz: float = 50.0              # /odom, /joint_states, /joint_targets in the bag
    status_hz: float = 1.0             # /episode/status heartbeat
    control_hz: float = 100.0          # locomotion controller rate (RobotLoop)
    compression: str = "zstd"
    max_seconds: float = 0.0           # > 0: end episodes after this much sim time (timeout); 0 = task timeouts
    gaits: tuple[str, ...] = ()        # gait words to cycle through (episode i: gaits[i % G]); () = drawn
    perturb: PerturbConfig = field(default_factory=PerturbConfig)
    dart: DartConfig = field(default_factory=DartConfig)

    def check(self) -> "CollectConfig":
        from quard_sim.tasks.vocabulary import FAMILIES, SPLITS
        bad = [f for f in self.families if f not in FAMILIES]
        if bad or not self.families:
            raise ValueError(f"unknown task families {bad}; choose from {', '.join(FAMILIES)}")
        bad = [f for f in self.drop_families if f not in FAMILIES]
        if bad:
            raise ValueError(f"unknown task families to drop {bad}; choose from {', '.join(FAMILIES)}")
        if set(self.families) <= set(self.drop_families):
            raise ValueError(f"--drop-families {','.join(self.drop_families)} leaves none of {','.join(self.families)}")
        if self.driver not in DRIVERS:
            raise ValueError(f"driver must be one of {DRIVERS}, got {self.driver!r}")
        if self.driver in ("policy", "dagger") and not self.policy:
            raise ValueError(f"--driver {self.driver} needs --policy CKPT")
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {self.beta}")
        if not (self.label_memory_s >= 0 and math.isfinite(self.label_memory_s)):
            raise ValueError(f"label_memory_s must be >= 0, got {self.label_memory_s}")
        if not 0.0 <= self.watch_target_deg <= 90.0:
            raise ValueError(f"watch_target_deg must be in [0, 90] (more would walk backwards), got {self.watch_target_deg}")
        if not (self.stop_track_gain >= 0 and math.isfinite(self.stop_track_gain)):
            raise ValueError(f"stop_track_gain must be >= 0, got {self.stop_track_gain}")
        if not 0.0 <= self.stop_bang_bang <= 1.0:   # also refuses NaN
            raise ValueError(f"stop_bang_bang must be in [0, 1] m, got {self.stop_bang_bang}")
        if not 0.0 <= self.stop_look_s <= 5.0:
            raise ValueError(f"stop_look_s must be in [0, 5] s, got {self.stop_look_s}")
        if self.stop_look_hold and not self.stop_look_s:
            raise ValueError("stop_look_hold needs stop_look_s > 0 (there is no look to hold still in)")
        if self.avoid_side not in ("", "left", "right"):
            raise ValueError(f"avoid_side must be 'left', 'right' or '', got {self.avoid_side!r}")
        if not 0.0 <= self.avoid_margin <= 1.0:   # also refuses NaN
            raise ValueError(f"avoid_margin must be in [0, 1] m, got {self.avoid_margin}")
        if not 0.05 <= self.obstacle_height <= 1.0:   # also refuses NaN
            raise ValueError(f"obstacle_height must be in [0.05, 1] m, got {self.obstacle_height}")
        if self.policy and not Path(self.policy).exists():
            raise ValueError(f"policy checkpoint {self.policy} does not exist")
        if self.source not in ("", "demo", "auto"):
            raise ValueError(f"source must be demo or auto, got {self.source!r}")
        i, n = self.shard
        if n < 1 or not 0 <= i < n:
            raise ValueError(f"shard must be I/N with 0 <= I < N, got {i}/{n}")
        if self.episodes < 0 or self.workers < 1:
            raise ValueError("episodes must be >= 0 and workers >= 1")
        if not (self.max_seconds >= 0 and math.isfinite(self.max_seconds)) or self.image_size < 16:
            raise ValueError("max_seconds must be >= 0 and image_size >= 16")
        from quard_sim.tasks.vocabulary import GAIT_WORDS
        if any(g not in GAIT_WORDS for g in self.gaits):
            raise ValueError(f"unknown gait words {list(self.gaits)}; choose from {', '.join(GAIT_WORDS)}")
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {self.split!r}")
        ratio = self.camera_hz / self.policy_hz
        if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
            raise ValueError("camera_hz must be a whole multiple of policy_hz")
        return self

    @property
    def label(self) -> str:
        return self.source or ("demo" if self.driver == "expert" else "auto")


@dataclass(frozen=True)
class Job:
    index: int
    family: str
    seed: int

    @property
    def episode_id(self) -> str:
        return f"{self.family}-{self.seed:07d}"


def plan(cfg: CollectConfig) -> list[Job]:
    """This shard's episodes of the collection."""
    i, n = cfg.shard
    jobs = [Job(k, cfg.families[k % len(cfg.families)], cfg.seed + k) for k in range(i, cfg.episodes, n)]
    return [j for j in jobs if j.family not in cfg.drop_families]  # the others keep their index, seed, gait


# --------------------------------------------------------------------------- drivers
def make_expert(scene, cfg: CollectConfig, **overrides):
    """The privileged expert with this collection's options."""
    from quard_sim.tasks.expert import Expert, ExpertConfig
    return Expert(scene, ExpertConfig(watch_target=math.radians(cfg.watch_target_deg),
                                      stop_track_gain=cfg.stop_track_gain, avoid_margin=cfg.avoid_margin,
                                      stop_look=cfg.stop_look_s, stop_look_hold=cfg.stop_look_hold,
                                      stop_bang_bang=cfg.stop_bang_bang,
                                      avoid_side=cfg.avoid_side, **overrides))


class ExpertDriver:
    def __init__(self, scene, job: Job, cfg: CollectConfig):
        self.expert = make_expert(scene, cfg)

    def act(self, state, frame: np.ndarray) -> np.ndarray:
        return self.expert.act(state)


class PerturbedDriver:
    """The expert, made sub-optimal: noise, a reaction delay and sometimes a wrong target."""

    def __init__(self, scene, job: Job, cfg: CollectConfig):
        p = cfg.perturb
        self.rng = np.random.default_rng([job.seed, 0x5EED])  # reproducible per episode
        self.noise = np.asarray(p.noise)
        self.expert = make_expert(scene, cfg)
        self.delay = collections.deque(maxlen=int(self.rng.integers(0, p.max_delay_ticks + 1)) + 1)
        self.wrong, self.wrong_window = None, (math.inf, math.inf)
        others = scene.others()
        if others and self.rng.random() < p.p_wrong_target:
            from quard_sim.tasks.success import SuccessConfig
            # A copy of the scene whose "target" stands where another object is.
            decoy = others[int(self.rng.integers(len(others)))]
            objs = [replace(o, xy=decoy.xy) if o.is_target else replace(o, xy=scene.target.xy) if o is decoy else o
                    for o in scene.objects]
            self.wrong = make_expert(replace(scene, objects=objs), cfg)
            timeout = SuccessConfig().timeouts.get(scene.family, 30.0)
            start = self.rng.uniform(0.0, 0.4 * timeout)
            self.wrong_window = (start, start + self.rng.uniform(*p.wrong_target_s))

    def act(self, state, frame: np.ndarray) -> np.ndarray:
        lo, hi = self.wrong_window
        cmd = (self.wrong if self.wrong is not None and lo <= state.t < hi else self.expert).act(state)
        cmd = np.array(cmd, dtype=float)
        cmd[:3] += self.rng.normal(0.0, self.noise)
        self.delay.append(cmd)
        return self.delay[0]  # the command of (delay) ticks ago: a late reaction


class PolicyDriver:
    """A trained GeRM checkpoint acting on the head-camera frames of its policy ticks."""

    _loaded: dict = {}  # checkpoint -> GermPolicy, loaded once per worker process

    def __init__(self, scene, job: Job, cfg: CollectConfig):
        if cfg.policy not in PolicyDriver._loaded:
            import torch
            torch.set_num_threads(1)  # one core per worker
            from germ_policy.policies.germ.modeling_germ import GermPolicy
            PolicyDriver._loaded = {cfg.policy: GermPolicy.load(cfg.policy)}
        self.policy = PolicyDriver._loaded[cfg.policy]
        self.policy.reset()
        self.instruction = scene.instruction
        self.frames = FrameHistory.of(self.policy)
        self.poses = FrameHistory.of(self.policy)   # for a policy that reads its own motion

    def act(self, state, frame: np.ndarray) -> np.ndarray:
        if self.policy.ego_motion:   # the true pose is what the simulator's /odom says
            poses = self.poses.push(np.array([*state.base_xy, state.yaw]))
            _, cmd = self.policy.act(self.frames.push(frame), self.instruction, poses=poses)
        else:
            _, cmd = self.policy.act(self.frames.push(frame), self.instruction)
        return cmd


class DaggerDriver:
    """DAgger (Ross et al., 2011): the policy drives, the expert labels every state it visits.

    Each tick executes the expert's command with probability ``beta`` and the policy's
    otherwise (their mixture policy), and keeps the expert's command in ``label`` for
    the bag's /expert_command.  The expert is asked every tick, so its own state (the
    search latch) follows the states the mixture really visits, and it forgets a target
    that has left the view for longer than the policy's image memory (``label_memory_s``):
    labels then say what the frames can explain.
    """

    def __init__(self, scene, job: Job, cfg: CollectConfig):
        self.policy = PolicyDriver(scene, job, cfg)
        self.expert = make_expert(scene, cfg, forget_after_s=cfg.label_memory_s)
        self.rng = np.random.default_rng([job.seed, 0xDA66])  # reproducible per episode
        self.beta = cfg.beta
        self.label: np.ndarray | None = None

    def act(self, state, frame: np.ndarray) -> np.ndarray:
        self.label = cs.clamp(self.expert.act(state))
        cmd = self.policy.act(state, frame)  # always: keeps the policy's frame history whole
        return self.label if self.rng.random() < self.beta else cmd


class DartDriver:
    """DART (Laskey et al., 2017): the expert drives through a disturbance and labels every state.

    Like DAgger the bag holds the expert's clean command for each visited state in ``label``
    (/expert_command), but the states come from the expert itself, drifted by correlated
    velocity noise and a short reaction delay, not from a policy: the data shows how to
    recover from the errors a learner makes (cutting a corner, turning past the target)
    while staying close to the expert's own distribution.  No checkpoint needed.
    """

    def __init__(self, scene, job: Job, cfg: CollectConfig):
        d = cfg.dart
        self.expert = make_expert(scene, cfg)
        self.rng = np.random.default_rng([job.seed, 0xDA27])  # reproducible per episode
        self.rho = math.exp(-1.0 / (cfg.policy_hz * d.correlation_s)) if d.correlation_s > 0 else 0.0
        self.sigma = np.asarray(d.noise, dtype=float)
        self.drift = self.rng.normal(0.0, self.sigma)  # start in the stationary distribution
        self.delay = collections.deque(maxlen=int(self.rng.integers(0, d.max_delay_ticks + 1)) + 1)
        self.label: np.ndarray | None = None

    def act(self, state, frame: np.ndarray) -> np.ndarray:
        self.label = cs.clamp(self.expert.act(state))
        self.drift = self.rho * self.drift + math.sqrt(1.0 - self.rho ** 2) * self.rng.normal(0.0, self.sigma)
        cmd = self.label.copy()
        # Only while the expert moves: a robot told to stand (before terminate) that keeps
        # drifting never meets the "standing still" rule, and learners err while moving.
        if np.abs(cmd[:3]).max() > 0.05:
            cmd[:3] += self.drift
        self.delay.append(cmd)
        return self.delay[0]


DRIVER_CLASSES = {"expert": ExpertDriver, "perturbed": PerturbedDriver, "policy": PolicyDriver,
                  "dagger": DaggerDriver, "dart": DartDriver}


# --------------------------------------------------------------------------- one episode
def _ns(t: float) -> int:
    return int(round(t * 1e9))


def episode_config(cfg: CollectConfig):
    from quard_sim.tasks.episode import EpisodeConfig
    from quard_sim.tasks.scenes import SceneConfig
    return EpisodeConfig(image_size=(cfg.image_size, cfg.image_size), policy_hz=cfg.policy_hz, split=cfg.split,
                         scene=SceneConfig(obstacle_height=cfg.obstacle_height))


def run_episode(job: Job, cfg: CollectConfig, episode=None) -> dict:
    """Simulate one episode and write its bag; returns a summary dict."""
    from low_level_ctrl.locomotion import Locomotion
    from quard_sim.robot_loop import RobotLoop
    from quard_sim.tasks.episode import Episode
    from quard_sim.tasks.success import Status
    from quard_sim.world import World

    final = cfg.out / job.episode_id
    if final.exists():
        return {"episode_id": job.episode_id, "family": job.family, "skipped": True}
    ep = episode or Episode(episode_config(cfg))
    gait = cfg.gaits[job.index % len(cfg.gaits)] if cfg.gaits else ""
    scene = ep.reset(job.family, seed=job.seed, split=cfg.split, gait=gait)
    world = ep.world
    loop = RobotLoop(world, Locomotion(), control_hz=cfg.control_hz, camera_hz=cfg.camera_hz)
    loop.reset()
    driver = DRIVER_CLASSES[cfg.driver](scene, job, cfg)
    meta = eb.EpisodeMeta(job.episode_id, family=scene.family, instruction=scene.instruction, seed=job.seed,
                          source=cfg.label, policy_checkpoint=str(cfg.policy), driver=cfg.driver)
    t0 = world.time
    frames = steps = 0
    with eb.EpisodeBagWriter(cfg.out, meta, compression=cfg.compression) as bag:
        def write_state(t: float) -> None:
            s, stamp = world.base_state(), _ns(t)
            bag.write("/odom", stamp, eb.odom_msg(stamp, s.pos, s.quat, s.lin_vel_body, s.ang_vel_body))
            bag.write("/joint_states", stamp, eb.joint_state_msg(stamp, World.JOINT_NAMES, world.joint_pos(), world.joint_vel()))
            bag.write("/joint_targets", stamp, eb.joint_targets_msg(stamp, World.JOINT_NAMES, loop.last_targets))

        odom_due = [t0 + 1.0 / cfg.odom_hz]

        def on_control(t: float) -> None:
            ep.note_contacts()  # as Episode.run does: contacts between policy ticks count
            if t >= odom_due[0] - 1e-9:
                write_state(t)
                odom_due[0] += 1.0 / cfg.odom_hz

        def write_frame(t: float) -> np.ndarray:
            rgb = world.render("head")
            bag.write(eb.IMAGE_TOPIC, _ns(t), eb.image_msg(_ns(t), rgb))
            return rgb

        bag.write(eb.STATUS_TOPIC, _ns(t0), eb.status_msg(_ns(t0), meta, eb.RUNNING, 0.0))
        bag.write("/instruction", _ns(t0), eb.string_msg(scene.instruction))
        write_state(t0)
        status_due = t0 + 1.0 / cfg.status_hz
        sub_ticks = int(round(cfg.camera_hz / cfg.policy_hz))
        while True:
            t = world.time
            frame = write_frame(t)
            frames += 1
            state = ep.task_state()
            cmd = cs.clamp(driver.act(state, frame))
            report = ep.update(state, cmd)
            status, detail = report.status, report.detail
            if not report.done and cfg.max_seconds > 0 and report.elapsed >= cfg.max_seconds - 1e-9:
                status, detail = Status.TIMEOUT, f"collector limit of {cfg.max_seconds:g} s"
            bag.write(eb.COMMAND_TOPIC, _ns(t), eb.command_msg(_ns(t), cmd))
            label = getattr(driver, "label", None)
            if label is not None:
                bag.write(eb.EXPERT_TOPIC, _ns(t), eb.command_msg(_ns(t), label))
            steps += 1
            if status != Status.RUNNING:
                break
            if t >= status_due - 1e-9:
                bag.write(eb.STATUS_TOPIC, _ns(t), eb.status_msg(_ns(t), meta, eb.RUNNING, report.elapsed))
                status_due += 1.0 / cfg.status_hz
            for k in range(sub_ticks):
                if k:
                    write_frame(world.time)
                    frames += 1
                if loop.run(cmd, 1.0 / cfg.camera_hz, on_control=on_control, stop_on_fall=True).fell:
                    break  # the next tick's success check sees the fall
        success = status == Status.SUCCESS
        if meta.source == "demo" and not success:
            meta = replace(meta, source="auto")  # a failed expert run is no demonstration
        t_end, outcome = world.time, eb.OUTCOME_OF_STATE[int(status)]
        bag.write(eb.STATUS_TOPIC, _ns(t_end), eb.status_msg(_ns(t_end), meta, int(status), report.elapsed, detail))
        path = bag.close(outcome=outcome, reward=1.0 if success else 0.0, detail=detail, source=meta.source)
    return {"episode_id": job.episode_id, "family": job.family, "skipped": False, "success": success,
            "status": outcome, "detail": detail, "steps": steps,
            "frames": frames, "sim_s": t_end - t0, "bytes": sum(f.stat().st_size for f in path.iterdir())}


# --------------------------------------------------------------------------- workers
_WORKER: dict = {}


def _init_worker(cfg: CollectConfig) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _WORKER["cfg"] = cfg


def _work(job: Job) -> dict:
    from quard_sim.tasks.episode import Episode
    cfg = _WORKER["cfg"]
    key = (cfg.image_size, cfg.policy_hz, cfg.split, cfg.obstacle_height)
    if _WORKER.get("episode_key") != key:  # one Episode per worker; it builds a World per scene
        _WORKER["episode"] = Episode(episode_config(cfg))
        _WORKER["episode_key"] = key
    try:
        return run_episode(job, cfg, _WORKER["episode"])
    except Exception as exc:  # one broken episode must not end the collection
        return {"episode_id": job.episode_id, "family": job.family, "skipped": False, "error": f"{type(exc).__name__}: {exc}"}


def collect(cfg: CollectConfig, progress: bool = True) -> list[dict]:
    """Collect this shard's episodes; returns one summary dict per episode."""
    cfg.check()
    cfg.out.mkdir(parents=True, exist_ok=True)
    jobs = plan(cfg)
    todo = [j for j in jobs if not (cfg.out / j.episode_id).exists()]
    results = [{"episode_id": j.episode_id, "family": j.family, "skipped": True}
               for j in jobs if (cfg.out / j.episode_id).exists()]
    bar = tqdm(total=len(todo), desc=f"collect {cfg.driver} -> {cfg.out}", unit="ep", disable=not progress,
               dynamic_ncols=True)
    ok = done = 0
    t_start = time.monotonic()

    def record(res: dict) -> None:
        nonlocal ok, done
        results.append(res)
        done += 1
        ok += bool(res.get("success"))
        bar.update(1)
        bar.set_postfix({"ep/s": f"{done / max(time.monotonic() - t_start, 1e-9):.2f}", "success": f"{ok / done:.0%}",
                         "errors": sum("error" in r for r in results)})
        if "error" in res:
            tqdm.write(f"episode {res['episode_id']} failed: {res['error']}")

    try:
        if cfg.workers == 1:
            _init_worker(cfg)
            for job in todo:
                record(_work(job))
        else:
            # spawn: every worker starts clean (no inherited MuJoCo / GL state).
            with ProcessPoolExecutor(cfg.workers, mp_context=get_context("spawn"), initializer=_init_worker,
                                     initargs=(cfg,)) as pool:
                futures = [pool.submit(_work, job) for job in todo]
                try:
                    for fut in as_completed(futures):
                        record(fut.result())
                except BrokenProcessPool:
                    tqdm.write("a worker process died (killed?); finished bags are kept, "
                               "re-run the same command to collect the rest")
                    raise
    finally:
        bar.close()
    return results


def format_summary(results: list[dict], wall_s: float) -> str:
    ran = [r for r in results if not r.get("skipped") and "error" not in r]
    lines = [f"{'family':<12}{'episodes':>9}{'success':>9}{'steps':>8}{'MB':>8}"]
    for fam in sorted({r["family"] for r in ran}):
        rs = [r for r in ran if r["family"] == fam]
        lines.append(f"{fam:<12}{len(rs):>9}{sum(r['success'] for r in rs) / len(rs):>9.0%}"
                     f"{sum(r['steps'] for r in rs):>8}{sum(r['bytes'] for r in rs) / 1e6:>8.1f}")
    skipped = sum(bool(r.get("skipped")) for r in results)
    errors = [r for r in results if "error" in r]
    if ran:
        lines.append(f"{len(ran)} episodes in {wall_s:.0f} s ({len(ran) / wall_s * 3600:.0f} episodes/h), "
                     f"{sum(r['bytes'] for r in ran) / 1e6 / len(ran):.2f} MB per episode")
    if skipped:
        lines.append(f"{skipped} episodes were already there (skipped)")
    if errors:
        lines.append(f"{len(errors)} episodes failed to run: " + ", ".join(r["episode_id"] for r in errors))
    return "\n".join(lines)


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard must look like I/N (e.g. 0/4), got {text!r}") from None
    return i, n


def parse_args(argv: list[str] | None) -> CollectConfig:
    d = CollectConfig()
    ap = argparse.ArgumentParser(prog="germ collect", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    ap.add_argument("--family", "--families", dest="families", default=",".join(d.families),
                    help="task family or comma-separated families (default: all five)")
    ap.add_argument("--drop-families", default="", metavar="FAMILIES",
                    help="comma-separated families whose planned episodes are left out; the others are "
                         "the same episodes as without it")
    ap.add_argument("--episodes", type=int, default=d.episodes, help="episodes in the whole collection")
    ap.add_argument("--workers", type=int, default=d.workers, help="worker processes (1 = in-process)")
    ap.add_argument("--seed", type=int, default=d.seed, help="episode i gets seed SEED+i")
    ap.add_argument("--shard", type=_shard, default=d.shard, help="I/N: collect episodes with i %% N == I")
    ap.add_argument("--driver", choices=DRIVERS, default=None, help="default: expert, or policy with --policy")
    ap.add_argument("--policy", default="", help="checkpoint directory for --driver policy / dagger")
    ap.add_argument("--beta", type=float, default=d.beta,
                    help="dagger: chance per tick of executing the expert's command instead of the policy's")
    ap.add_argument("--label-memory-s", type=float, default=d.label_memory_s,
                    help="dagger: the labelling expert searches again for a target out of view this long "
                         "(0 = fully privileged labels)")
    ap.add_argument("--dart-scale", type=float, default=1.0,
                    help="dart: multiply the drift's standard deviations (0 = the expert, delayed)")
    ap.add_argument("--dart-delay", type=int, default=d.dart.max_delay_ticks,
                    help="dart: each episode executes 0..N policy ticks late (0 = no delay)")
    ap.add_argument("--dart-fields", default=",".join(DART_FIELDS), metavar="FIELDS",
                    help="dart: the comma-separated velocity fields that drift (default: vx,vy,wz; e.g. vx,vy "
                         "drifts the path but never the heading); the others execute the expert's own")
    ap.add_argument("--watch-target", type=float, default=d.watch_target_deg, metavar="DEG",
                    help="the expert walks crabwise facing its target while its path turns at most DEG "
                         "from it (0 = it faces along its path; ExpertConfig.watch_target)")
    ap.add_argument("--stop-track-gain", type=float, default=d.stop_track_gain, metavar="PER_S",
                    help="stop: the expert holds its heading and steps towards the ball's sideways offset at "
                         "this gain (ExpertConfig.stop_track_gain; 0 = it intercepts the ball's roll)")
    ap.add_argument("--stop-look", type=float, default=d.stop_look_s, metavar="S",
                    help="stop: the expert stands facing the ball it found this many seconds before it "
                         "intercepts, so its history shows the ball's drift (ExpertConfig.stop_look; 0 = at once)")
    ap.add_argument("--stop-look-hold", action="store_true",
                    help="with --stop-look: once it faces the found ball the expert holds its heading for the "
                         "rest of the look, so the ball's drift shows in the image (ExpertConfig.stop_look_hold)")
    ap.add_argument("--stop-bang-bang", type=float, default=d.stop_bang_bang, metavar="M",
                    help="stop: the expert intercepts at one speed per body axis (the speed word's, or still "
                         "within M of its goal on that axis), so its sidesteps fall on one vy bin "
                         "(ExpertConfig.stop_bang_bang; 0 = straight at the goal, slowing near it)")
    ap.add_argument("--avoid-margin", type=float, default=d.avoid_margin, metavar="M",
                    help="go_avoid: the expert's path keeps this many metres more from the obstacle "
                         "(ExpertConfig.avoid_margin; 0 = the planner's default)")
    ap.add_argument("--avoid-side", choices=("left", "right"), default=d.avoid_side or None,
                    help="go_avoid: the expert passes the obstacle on this side, as seen from its start "
                         "(ExpertConfig.avoid_side; default: the shorter side)")
    ap.add_argument("--obstacle-height", type=float, default=d.obstacle_height, metavar="M",
                    help="go_avoid: the obstacle's height (SceneConfig.obstacle_height; at the default it is taller "
                         "than the head camera and hides the target from the start)")
    ap.add_argument("--out", type=Path, default=None, help="dataset folder (default: bags/<driver>)")
    ap.add_argument("--source", choices=("demo", "auto"), default="", help="label (default: demo for expert)")
    ap.add_argument("--image-size", type=int, default=d.image_size, help="square camera frames, px")
    ap.add_argument("--split", default=d.split, help="seen | held_out objects and phrasings")
    ap.add_argument("--max-seconds", type=float, default=d.max_seconds,
                    help="end each episode (timeout) after this much sim time; 0 = the task's own timeout")
    ap.add_argument("--gaits", default="", help="comma-separated gait words to cycle through "
                    "(e.g. trotting,bounding); default: drawn per scene")
    a = ap.parse_args(argv)
    driver = a.driver or ("policy" if a.policy else "expert")
    out = a.out or Path("bags") / driver
    families = tuple(f.strip() for f in a.families.split(",") if f.strip())
    if not (a.dart_scale >= 0 and math.isfinite(a.dart_scale)):
        ap.error(f"--dart-scale must be >= 0, got {a.dart_scale}")
    if a.dart_delay < 0:
        ap.error(f"--dart-delay must be >= 0, got {a.dart_delay}")
    fields = tuple(f.strip() for f in a.dart_fields.split(",") if f.strip())
    if not fields or set(fields) - set(DART_FIELDS):
        ap.error(f"--dart-fields takes some of {','.join(DART_FIELDS)}, got {a.dart_fields!r}")
    # A field left out gets zero drift; its random draws still happen, so the fields kept drift
    # exactly as they would with all three.
    dart = replace(d.dart, max_delay_ticks=a.dart_delay,
                   noise=tuple(a.dart_scale * x * (f in fields) for x, f in zip(d.dart.noise, DART_FIELDS)))
    drop = tuple(f.strip() for f in a.drop_families.split(",") if f.strip())
    return replace(d, dart=dart, families=families, drop_families=drop, episodes=a.episodes, workers=a.workers, seed=a.seed, shard=a.shard,
                   driver=driver, policy=a.policy, beta=a.beta, label_memory_s=a.label_memory_s,
                   watch_target_deg=a.watch_target, stop_track_gain=a.stop_track_gain,
                   stop_look_s=a.stop_look, stop_look_hold=a.stop_look_hold, stop_bang_bang=a.stop_bang_bang,
                   avoid_margin=a.avoid_margin,
                   avoid_side=a.avoid_side or "", obstacle_height=a.obstacle_height, out=out, source=a.source, image_size=a.image_size, split=a.split,
                   max_seconds=a.max_seconds, gaits=tuple(g.strip() for g in a.gaits.split(",") if g.strip()))


def main(argv: list[str] | None = None) -> int:
    try:
        cfg = parse_args(argv).check()
    except ValueError as exc:
        print(f"germ collect: {exc}", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    try:
        results = collect(cfg)
    except BrokenProcessPool:
        return 1
    print(format_summary(results, time.monotonic() - t0))
    return 1 if any("error" in r for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
