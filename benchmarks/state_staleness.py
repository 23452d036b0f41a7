"""How stale robot state and late joint targets change the trot's turning (ROS-free).

Through the ROS graph the gait controller gets the robot's state over /odom and
/joint_states and its targets reach the physics a few ms late.  This replays
that in one process, at physics-step resolution, for a turn on the spot and a
walking turn (trot, 3 s of sim time each), and reports the yaw turned as a
fraction of the in-process loop's (state fresh at every 100 Hz tick):

* state sampled at 50 Hz and held, the controller on a 100 Hz timer (the graph
  before locomotion_node ticked on state), for every phase between the clocks;
* a constant state lag; targets applied late (sim_node's lockstep allows 4 ms);
* state at 100 Hz, ticks on it, targets 4 ms late (the graph now).

    source tools/env.sh && python benchmarks/state_staleness.py [--seconds 3]

The last printed line is one JSON object of the figures.
"""
from __future__ import annotations

import argparse
import json
import math
from collections import deque

import numpy as np
from tqdm import tqdm

from low_level_ctrl import command_space as cs
from low_level_ctrl.locomotion import Locomotion
from quard_sim.world import World

CONTROL_STEPS = 5          # 100 Hz control on 2 ms physics
COMMANDS = {"turn on the spot": (0.0, 0.9), "walking turn": (0.5, 0.5)}   # (vx, wz)


def turn(vx: float, wz: float, seconds: float, sample_every: int = 1, phase: int = 0,
         state_lag: int = 0, target_delay: int = 0) -> tuple[float, bool]:
    """Yaw turned (rad) and whether the robot fell.  All arguments in physics steps:
    the controller ticks every CONTROL_STEPS on the state sampled every ``sample_every``
    steps (at ``phase``) and ``state_lag`` steps old; its targets apply ``target_delay``
    steps after the tick."""
    cmd = cs.STAND.copy()
    cmd[cs.INDEX["vx"]], cmd[cs.INDEX["wz"]] = vx, wz
    world = World()
    world.reset()
    loco = Locomotion()
    history = deque(maxlen=state_lag + 1)
    held, pending = None, deque()
    turned, prev = 0.0, world.base_state().rpy[2]
    fell = False
    for k in range(int(round(seconds / world.dt))):
        history.append((world.base_state(), world.joint_pos(), world.joint_vel()))
        if held is None or k % sample_every == phase:
            held = history[0]
        if k % CONTROL_STEPS == 0:
            loco.set_command(cmd, world.time)
            pending.append((k + target_delay, loco.step(*held, world.time)))
        while pending and pending[0][0] <= k:
            world.set_joint_targets(pending.popleft()[1])
        world.step()
        yaw = world.base_state().rpy[2]
        turned += math.remainder(yaw - prev, 2 * math.pi)
        prev = yaw
        if world.fallen():
            fell = True
            break
    world.close()
    return turned, fell


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    variants = {"fresh state every tick (in-process)": {}}
    variants.update({f"50 Hz state held, phase {2 * p} ms": dict(sample_every=10, phase=p) for p in range(10)})
    variants.update({f"state {2 * n} ms old": dict(state_lag=n) for n in (2, 5, 10)})
    variants.update({f"targets {2 * n} ms late": dict(target_delay=n) for n in (2, 6)})
    variants["100 Hz state, ticks on it, targets 4 ms late"] = dict(sample_every=5, target_delay=2)
    runs = [(v, c) for v in variants for c in COMMANDS]
    results = {}
    for v, c in tqdm(runs, desc="replays", unit="run"):
        results[v, c] = turn(*COMMANDS[c], args.seconds, **variants[v])
    base = {c: results["fresh state every tick (in-process)", c][0] for c in COMMANDS}

    def ratio(v, c):
        yaw, fell = results[v, c]
        return yaw / base[c], fell

    head = f"{'state / targets':<46}" + "".join(f"{c:>22}" for c in COMMANDS)
    print(f"yaw turned in {args.seconds:g} s of trot, as a fraction of the in-process loop's")
    print(head)
    print("-" * len(head))
    for v in variants:
        cells = []
        for c in COMMANDS:
            r, fell = ratio(v, c)
            cells.append(f"{r:>15.2f}{' (fell)' if fell else '       '}")
        print(f"{v:<46}" + "".join(cells))
    held = [ratio(v, c)[0] for v in variants if v.startswith("50 Hz") for c in COMMANDS]
    now = [ratio("100 Hz state, ticks on it, targets 4 ms late", c)[0] for c in COMMANDS]
    figures = {"fresh_turn_rad": round(base["turn on the spot"], 3),
               "held_50hz_min_ratio_x": round(min(held), 2), "held_50hz_median_ratio_x": round(float(np.median(held)), 2),
               "held_50hz_max_ratio_x": round(max(held), 2),
               "state_20ms_old_ratio_x": round(float(np.mean([ratio("state 20 ms old", c)[0] for c in COMMANDS])), 2),
               "synced_100hz_min_ratio_x": round(min(now), 2)}
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
