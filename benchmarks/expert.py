"""Expert benchmark: success rate per task family, gait fields, speed per speed word.

    python benchmarks/expert.py                        # 100 episodes per family, all gaits (MuJoCo)
    python benchmarks/expert.py --episodes 10          # quick figure
    python benchmarks/expert.py --gaits trotting       # only the gait the controller walks reliably
    python benchmarks/expert.py --backend kinematic    # the planner alone, without legs (seconds)
    python benchmarks/expert.py --watch-target 80      # crab-walk facing the target (ExpertConfig.watch_target)
    python benchmarks/expert.py --avoid-margin 0.2     # more room round go_avoid's obstacle (ExpertConfig.avoid_margin)
    python benchmarks/expert.py --avoid-side left      # go_avoid always passes its obstacle on the left

Episode i of a family uses seed --seed + i, gait word gaits[i % G] and speed
word speeds[(i + i // L) % S] (G gaits, S speeds, L = lcm(G, S)), so that every gait and
every speed word appears early and the first G*S episodes hold every pair (with
i // G in place of i // L, two gaits never met "quickly").  "out of view" is the share of the
walking ticks, after the target was first seen, with the target outside the head camera's
view: what a policy imitating the expert from images cannot see.
The last line is one JSON object of figures.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time
from collections import defaultdict

import numpy as np
from tqdm import tqdm

from low_level_ctrl import command_space as cs
from quard_sim.tasks import vocabulary as V
from quard_sim.tasks.episode_trace import HALF_FOV, obstacle_clearance
from quard_sim.tasks.expert import Expert, ExpertConfig
from quard_sim.tasks.instructions import render, with_words
from quard_sim.tasks.scenes import make_scene
from quard_sim.tasks.success import Status, TaskCheck, bearing

I = cs.INDEX


def run_kinematic(scene, cfg: ExpertConfig):
    from quard_sim.tasks.kinematic_world import KinematicWorld
    world, expert, check = KinematicWorld(scene), Expert(scene, cfg), TaskCheck(scene)
    ticks = []
    while True:
        st = world.task_state()
        cmd = expert.act(st)
        st.terminate = bool(cmd[I["terminate"]] > 0.5)
        out = check.update(st)
        ticks.append((st, cmd))
        if out.done:
            return out.status, out.detail, st.t, ticks
        world.step(cmd, 0.2)


def run_mujoco(episode, scene, cfg: ExpertConfig):
    ticks = []
    scene = episode.reset(instruction=scene.instruction, seed=scene.seed, split=scene.split)
    report = episode.run(Expert(scene, cfg).act, on_tick=lambda r: ticks.append((r.state, r.command)))
    return report.status, report.detail, report.elapsed, ticks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100, help="per family")
    ap.add_argument("--families", default=",".join(V.FAMILIES))
    ap.add_argument("--gaits", default=",".join(V.GAIT_WORDS))
    ap.add_argument("--speeds", default=",".join(V.SPEED_WORDS))
    ap.add_argument("--split", choices=V.SPLITS, default="seen")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", choices=("mujoco", "kinematic"), default="mujoco")
    ap.add_argument("--watch-target", type=float, default=0.0, metavar="DEG",
                    help="ExpertConfig.watch_target in degrees (0 = face along the path)")
    ap.add_argument("--stop-track-gain", type=float, default=0.0, metavar="PER_S",
                    help="ExpertConfig.stop_track_gain: stop tracks the ball's sideways offset (0 = intercept)")
    ap.add_argument("--stop-bang-bang", type=float, default=0.0, metavar="M",
                    help="ExpertConfig.stop_bang_bang: stop steps at one speed per axis, still within this of "
                         "the goal (0 = straight at it)")
    ap.add_argument("--stop-pursue", action="store_true",
                    help="ExpertConfig.stop_pursue: stop walks straight at the ball it sees (default: intercepts)")
    ap.add_argument("--stop-look-hold", action="store_true",
                    help="ExpertConfig.stop_look_hold: with --stop-look, hold the heading once the ball is faced")
    ap.add_argument("--stop-look", type=float, default=0.0, metavar="S",
                    help="ExpertConfig.stop_look: stop stands facing the found ball this long first (0 = at once)")
    ap.add_argument("--avoid-margin", type=float, default=0.0, metavar="M",
                    help="ExpertConfig.avoid_margin: metres more room round go_avoid's obstacle (0 = default)")
    ap.add_argument("--avoid-side", choices=("left", "right"), default="",
                    help="ExpertConfig.avoid_side: go_avoid passes its obstacle on this side (default: shorter)")
    a = ap.parse_args()
    if not 0.0 <= a.watch_target <= 90.0:  # as germ collect: more would walk backwards
        ap.error(f"--watch-target must be in [0, 90] degrees, got {a.watch_target}")
    if not (0.0 <= a.avoid_margin <= 1.0):
        ap.error(f"--avoid-margin must be in [0, 1] m, got {a.avoid_margin}")
    expert_cfg = ExpertConfig(watch_target=math.radians(a.watch_target), stop_track_gain=a.stop_track_gain,
                              avoid_margin=a.avoid_margin, stop_look=a.stop_look, stop_look_hold=a.stop_look_hold,
                              stop_bang_bang=a.stop_bang_bang, stop_pursue=a.stop_pursue,
                              avoid_side=a.avoid_side)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    families, gaits, speeds = (s.split(",") for s in (a.families, a.gaits, a.speeds))
    for name, given, known in (("family", families, V.FAMILIES), ("gait", gaits, V.GAIT_WORDS),
                               ("speed", speeds, V.SPEED_WORDS)):
        bad = [g for g in given if g not in known]
        if bad:
            raise SystemExit(f"unknown {name} {bad}; choose from {', '.join(known)}")
    episode = None
    if a.backend == "mujoco":
        from quard_sim.tasks.episode import Episode, EpisodeConfig
        episode = Episode(EpisodeConfig(split=a.split))

    rows = []
    t0 = time.perf_counter()
    jobs = [(f, i) for f in families for i in range(a.episodes)]
    pair_cycle = math.lcm(len(gaits), len(speeds))
    bar = tqdm(jobs, desc=f"expert ({a.backend})", unit="ep", dynamic_ncols=True, mininterval=2.0)
    ok = 0
    for n, (family, i) in enumerate(bar, 1):
        seed = a.seed + i
        gait, speed = gaits[i % len(gaits)], speeds[(i + i // pair_cycle) % len(speeds)]
        base = make_scene(family, seed, split=a.split)
        spec = with_words(base.spec, speed=speed, gait=gait)
        scene = make_scene(family, seed, split=a.split, spec=spec, instruction=render(spec, a.split, index=i % 2 if a.split == "seen" else 0))
        status, detail, elapsed, ticks = (run_kinematic(scene, expert_cfg) if episode is None
                                          else run_mujoco(episode, scene, expert_cfg))
        cmds = np.array([c for _, c in ticks])
        v_cmd = np.hypot(cmds[:, I["vx"]], cmds[:, I["vy"]])
        moving = v_cmd > 0.05
        v_meas = np.array([st.speed for st, _ in ticks])
        in_view = np.array([abs(bearing(st, st.ball_xy if family == "stop" else scene.target.xy)) <= HALF_FOV
                            for st, _ in ticks])
        walking_seen = (v_cmd > 0.1) & (np.cumsum(in_view) > 0)
        gaps = [obstacle_clearance(scene, st.base_xy) for st, _ in ticks]
        clearance = min(gaps) if gaps and gaps[0] is not None else np.nan
        ok += status == Status.SUCCESS
        rows.append(dict(family=family, seed=seed, gait=gait, speed=speed, status=status.name, detail=detail,
                         elapsed=elapsed, gait_match=bool(all(cs.gait_of(c) == V.GAIT_WORDS[gait] for c in cmds)),
                         v_cmd=float(v_cmd[moving].mean()) if moving.any() else np.nan,
                         v_meas=float(v_meas[moving].mean()) if moving.any() else np.nan,
                         walk_ticks=int(walking_seen.sum()), walk_out_of_view=int((walking_seen & ~in_view).sum()),
                         clearance=clearance))
        bar.set_postfix(success=f"{ok / n:.0%}")
    wall = time.perf_counter() - t0

    def pct(rs):
        return 100.0 * np.mean([r["status"] == "SUCCESS" for r in rs]) if rs else float("nan")

    by = defaultdict(list)
    for r in rows:
        by[r["family"]].append(r)
    print(f"\nExpert on the {a.backend} backend, split {a.split}, {a.episodes} episodes per family, "
          f"gaits {','.join(gaits)}, {wall:.0f} s wall")
    def out_of_view(rs):
        return 100.0 * sum(r["walk_out_of_view"] for r in rs) / max(sum(r["walk_ticks"] for r in rs), 1)

    head = (f"{'family':<12} {'success %':>9} " + " ".join(f"{g:>10}" for g in gaits)
            + f" {'mean s':>7} {'out of view %':>13}  failures")
    print(head)
    print("-" * len(head))
    for f in families:
        rs = by[f]
        fails = defaultdict(int)
        for r in rs:
            if r["status"] != "SUCCESS":
                fails[f"{r['status'].lower()}: {r['detail'].split(' instead')[0]}"] += 1
        per_gait = " ".join(f"{pct([r for r in rs if r['gait'] == g]):>10.0f}" for g in gaits)
        mean_t = np.mean([r["elapsed"] for r in rs if r["status"] == "SUCCESS"] or [np.nan])
        top = ", ".join(f"{k} x{v}" for k, v in sorted(fails.items(), key=lambda kv: -kv[1])[:3])
        print(f"{f:<12} {pct(rs):>9.1f} {per_gait} {mean_t:>7.1f} {out_of_view(rs):>13.1f}  {top}")
    print(f"{'all':<12} {pct(rows):>9.1f} " + " ".join(f"{pct([r for r in rows if r['gait'] == g]):>10.1f}" for g in gaits))
    failed = [r for r in rows if r["status"] != "SUCCESS"]
    if failed:
        print("failed episodes: " + "; ".join(f"{r['family']} seed {r['seed']} {r['speed']} {r['gait']}: "
                                              f"{r['detail']}" for r in failed[:12]))

    print(f"\n{'speed word':<10} {'cmd m/s':>8} {'measured m/s':>13}   (ticks with a walking command, all families)")
    speed_cmd, speed_meas = {}, {}
    for s in speeds:
        rs = [r for r in rows if r["speed"] == s and np.isfinite(r["v_cmd"])]
        speed_cmd[s] = float(np.mean([r["v_cmd"] for r in rs])) if rs else float("nan")
        speed_meas[s] = float(np.mean([r["v_meas"] for r in rs])) if rs else float("nan")
        print(f"{s:<10} {speed_cmd[s]:>8.2f} {speed_meas[s]:>13.2f}")
    clear = [r["clearance"] for r in rows if np.isfinite(r["clearance"])]
    if clear:   # go_avoid: how close the base centre came to the obstacle's surface
        print(f"\ngo_avoid: closest approach of the base centre to the obstacle, median {np.median(clear):.2f} m, "
              f"least {min(clear):.2f} m (the body's half width is ~0.15 m, half length ~0.33 m)")
    gait_match = 100.0 * np.mean([r["gait_match"] for r in rows])
    print(f"\ngait fields match the gait word in {gait_match:.1f} % of episodes (every command checked)")

    ordered = [speed_cmd[s] for s in V.SPEED_WORDS if s in speed_cmd]
    figures = {f"{f}_success_pct": round(pct(by[f]), 1) for f in families}
    figures.update({f"{g}_success_pct": round(pct([r for r in rows if r["gait"] == g]), 1) for g in gaits})
    figures.update({f"{f}_walking_out_of_view_pct": round(out_of_view(by[f]), 1) for f in families})
    figures.update({
        "min_family_success_pct": round(min(pct(by[f]) for f in families), 1),
        "all_success_pct": round(pct(rows), 1),
        "gait_match_pct": round(gait_match, 1),
        **{f"cmd_speed_{s}_mps": round(v, 3) for s, v in speed_cmd.items()},
        **{f"measured_speed_{s}_mps": round(v, 3) for s, v in speed_meas.items()},
        "speed_ordered": bool(len(ordered) > 1 and all(x < y for x, y in zip(ordered, ordered[1:]))),
        "episodes_per_family": a.episodes,
        "backend": a.backend,
        "watch_target_deg": a.watch_target,
        "avoid_margin_m": a.avoid_margin,
        "avoid_side": a.avoid_side,
        "go_avoid_clearance_median_m": round(float(np.median(clear)), 3) if clear else None,
        "wall_s": round(wall, 1),
    })
    print(json.dumps({k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in figures.items()}))


if __name__ == "__main__":
    main()
