"""Expert and planner: command fields, kinematic rollouts per family, search, determinism."""
import dataclasses
import math

import numpy as np
import pytest

from low_level_ctrl import command_space as cs
from quard_sim.tasks import vocabulary as V
from quard_sim.tasks.expert import PHASES, Expert, ExpertConfig
from quard_sim.tasks.instructions import with_words
from quard_sim.tasks.kinematic_world import KinematicWorld
from quard_sim.tasks.path_planner import Circle, GridPlanner, Rect, clearance
from quard_sim.tasks.scenes import make_scene
from quard_sim.tasks.success import Status, TaskCheck, bearing

I = cs.INDEX


def rollout(scene, max_ticks=300, cfg=None, phases=None):
    """Expert (``cfg``: its ExpertConfig) in the kinematic world at 5 Hz; returns (outcome, commands,
    states); ``phases``, a list, gets the expert's phase of every tick."""
    world, expert, check = KinematicWorld(scene), Expert(scene, cfg), TaskCheck(scene)
    cmds, states = [], []
    for _ in range(max_ticks):
        st = world.task_state()
        cmd = expert.act(st)
        st.terminate = bool(cmd[I["terminate"]] > 0.5)
        out = check.update(st)
        cmds.append(cmd), states.append(st)
        if phases is not None:
            phases.append(expert.phase)
        if out.done:
            return out, np.array(cmds), states
        world.step(cmd, 0.2)
    raise AssertionError("episode did not end")


def scene_with(family, seed, speed=None, gait=None):
    s = make_scene(family, seed)
    return make_scene(family, seed, spec=with_words(s.spec, speed, gait))


@pytest.mark.parametrize("family", V.FAMILIES)
def test_expert_succeeds_in_the_kinematic_world(family):
    for seed in range(6):
        phases = []
        out, cmds, _ = rollout(make_scene(family, seed), phases=phases)
        assert out.status == Status.SUCCESS, (family, seed, out)
        assert cmds[-1][I["terminate"]] == 1.0 and np.all(cmds[:-1, I["terminate"]] == 0.0)
        assert set(phases) <= set(PHASES), set(phases) - set(PHASES)   # what germ eval --expert-phases accepts


@pytest.mark.parametrize("gait", V.GAIT_WORDS)
def test_gait_fields_follow_the_gait_word(gait):
    out, cmds, _ = rollout(scene_with("go_to", 2, gait=gait))
    assert out.status == Status.SUCCESS
    assert {cs.gait_of(c) for c in cmds} == {V.GAIT_WORDS[gait]}
    assert np.all(cmds >= cs.LOW) and np.all(cmds <= cs.HIGH)


def test_speed_words_order_the_speed_and_cap_it():
    means = {}
    for speed in V.SPEED_WORDS:
        speeds = []
        for seed in range(3):
            _, cmds, _ = rollout(scene_with("go_to", seed, speed=speed))
            v = np.hypot(cmds[:, I["vx"]], cmds[:, I["vy"]])
            assert v.max() <= V.SPEED_WORDS[speed] + 1e-9
            assert np.abs(cmds[:, I["wz"]]).max() <= V.TURN_RATES[speed] + 1e-9
            speeds.extend(v[v > 0.05])
        means[speed] = np.mean(speeds)
    assert means["slowly"] < means["normally"] < means["quickly"]


def test_go_avoid_path_keeps_clear_of_the_obstacle():
    for seed in range(5):
        s = make_scene("go_avoid", seed)
        out, _, states = rollout(s)
        assert out.status == Status.SUCCESS
        obs = s.by_role("obstacle")[0]
        closest = min(math.dist(st.base_xy, obs.xy) for st in states)
        assert closest > obs.half + 0.3


def test_avoid_margin_widens_the_berth_round_the_obstacle_only_in_go_avoid():
    """avoid_margin: go_avoid's path passes further from the obstacle, still succeeding; the
    tunnels' passage keeps the default inflation (a wider one would close it)."""
    wider = ExpertConfig(avoid_margin=0.3)
    gains = []
    for seed in range(5):
        s = make_scene("go_avoid", seed)
        obs = s.by_role("obstacle")[0]
        closest = []
        for cfg in (None, wider):
            out, _, states = rollout(s, cfg=cfg)
            assert out.status == Status.SUCCESS, (seed, out.detail)
            closest.append(min(math.dist(st.base_xy, obs.xy) for st in states))
        gains.append(closest[1] - closest[0])
    assert min(gains) > 0.05 and np.mean(gains) > 0.15
    tunnel = make_scene("go_through", 0)
    assert Expert(tunnel, wider)._planner(tunnel.objects).cfg == Expert(tunnel)._planner(tunnel.objects).cfg
    out, _, _ = rollout(tunnel, cfg=wider)
    assert out.status == Status.SUCCESS


def test_avoid_side_passes_the_obstacle_on_that_side_and_still_succeeds():
    """avoid_side: go_avoid walks past its obstacle on the named side (seen from the start, facing
    the target) whatever the obstacle's offset; the default takes either side."""
    sides = {"": [], "left": [], "right": []}
    for seed in range(6):
        s = make_scene("go_avoid", seed)
        obs, start = s.by_role("obstacle")[0], np.array(s.robot_start[:2])
        d = np.subtract(s.target.xy, start)
        d /= np.linalg.norm(d)
        left = np.array([-d[1], d[0]])
        for side in sides:
            out, _, states = rollout(s, cfg=ExpertConfig(avoid_side=side))
            assert out.status == Status.SUCCESS, (seed, side, out.detail)
            xy = np.array([st.base_xy for st in states]) - start
            passing = np.argmin(np.abs(xy @ d - np.dot(np.subtract(obs.xy, start), d)))
            sides[side].append(float(xy[passing] @ left - np.dot(np.subtract(obs.xy, start), left)))
    assert min(sides["left"]) > 0.3 and max(sides["right"]) < -0.3
    assert min(sides[""]) < 0 < max(sides[""])
    with pytest.raises(ValueError, match="avoid_side"):
        ExpertConfig(avoid_side="up")


def test_same_seed_same_expert_trajectory():
    for family in ("stop", "go_through"):
        _, a, sa = rollout(make_scene(family, 11))
        _, b, sb = rollout(make_scene(family, 11))
        assert np.array_equal(a, b) and [s.base_xy for s in sa] == [s.base_xy for s in sb]
        _, c, _ = rollout(make_scene(family, 12))
        assert len(c) != len(a) or not np.array_equal(a, c)


def test_planner_goes_around_and_refuses_an_enclosed_goal():
    obstacles = [Circle(1.0, 0.0, 0.4), Rect(2.5, 0.0, 0.3, 0.2, 1.0)]
    planner = GridPlanner(obstacles)
    path = planner.plan((0.0, 0.0), (4.0, 0.0))
    assert path[0] == (0.0, 0.0) and path[-1] == (4.0, 0.0)
    pts = np.concatenate([np.linspace(a, b, 20) for a, b in zip(path[:-1], path[1:])])
    clear = clearance(obstacles, pts[:, 0], pts[:, 1])
    assert clear.min() >= planner.cfg.robot_radius - planner.cfg.cell
    ring = [Circle(3 * math.cos(a), 3 * math.sin(a), 0.5) for a in np.linspace(0, 2 * math.pi, 24, endpoint=False)]
    with pytest.raises(ValueError, match="no collision-free path"):
        GridPlanner(ring).plan((0.0, 0.0), (5.0, 0.0))
    with pytest.raises(ValueError, match="outside the planning grid"):
        planner.plan((0.0, 0.0), (40.0, 0.0))


def test_standing_still_rarely_stops_the_ball():
    """The stop family must need the robot to move: the ball's line misses the start."""
    stopped = 0
    for seed in range(30):
        scene = make_scene("stop", seed)
        world, check = KinematicWorld(scene), TaskCheck(scene)
        while not (out := check.update(world.task_state())).done:
            world.step(cs.STAND, 0.2)
        stopped += out.status == Status.SUCCESS
    assert stopped <= 6


def test_expert_stands_still_when_the_ball_arrives():
    """Stepping legs kick the ball away: the expert braces before the touch."""
    braced = 0
    for seed in range(8):
        scene = make_scene("stop", seed)
        out, cmds, states = rollout(scene)
        assert out.status == Status.SUCCESS
        first = next(k for k, st in enumerate(states) if scene.target.body in st.touching)
        braced += bool(np.all(cmds[first - 1, [I["vx"], I["vy"], I["wz"]]] == 0.0))
    assert braced >= 6


@pytest.mark.parametrize("gait, floor", [("bounding", -0.05), ("pacing", -0.3), ("trotting", -0.5)])
def test_weak_gaits_do_not_back_up_while_turning(gait, floor):
    # A bound barely turns while backing up and a fast pace tips over: the expert turns first.
    scene = scene_with("go_to", 3, gait=gait)
    expert, st = Expert(scene), KinematicWorld(scene).task_state()
    back = (-0.5 * math.cos(st.yaw), -0.5 * math.sin(st.yaw))       # 0.5 m/s straight backwards
    turning = expert._command(*back, 1.0, st)
    straight = expert._command(*back, 0.0, st)
    assert turning[I["vx"]] == pytest.approx(floor, abs=1e-6)
    assert straight[I["vx"]] == pytest.approx(-0.5, abs=1e-6)     # no turn: backing up is fine


def _facing(scene, bearing_deg):
    """The scene with the robot turned so that its target lies ``bearing_deg`` off its heading."""
    x, y, _ = scene.robot_start
    tx, ty = scene.target.xy
    yaw = math.atan2(ty - y, tx - x) - math.radians(bearing_deg)
    return dataclasses.replace(scene, robot_start=(x, y, yaw))


@pytest.mark.parametrize("family", ["go_to", "distinguish", "go_through"])
def test_expert_searches_left_for_a_target_out_of_view(family):
    """Behind on either side, the expert turns left on the spot until the target is in view:
    the camera cannot tell which way is shorter, so a policy could not imitate that choice."""
    for side in (-1, 1):
        scene = _facing(make_scene(family, 4), side * 150)
        out, cmds, states = rollout(scene)
        assert out.status == Status.SUCCESS
        expert = Expert(scene)
        k = 0
        while abs(bearing(states[k], scene.target.xy)) >= expert.cfg.search_view:
            assert cmds[k][I["wz"]] == pytest.approx(expert.w_max)
            assert cmds[k][I["vx"]] == cmds[k][I["vy"]] == 0.0
            k += 1
        turned = math.degrees(cmds[:k, I["wz"]].sum() * 0.2)
        assert (turned > 150) if side < 0 else (60 < turned < 150)   # the long way round, from the right


def test_expert_turns_the_short_way_to_a_target_in_view():
    scene = _facing(make_scene("distinguish", 4), -20)      # in view, on the right
    _, cmds, _ = rollout(scene)
    assert cmds[0][I["wz"]] < 0


def test_expert_with_a_memory_searches_again_for_a_target_long_out_of_view():
    """forget_after_s (DAgger labels): a target that left the view turns the short way while the
    policy's frames still hold it, then the search starts again; the demo expert never forgets."""
    scene = make_scene("distinguish", 4)
    seen_at = KinematicWorld(_facing(scene, -20)).task_state()             # in view, on the right
    lost = lambda t: dataclasses.replace(KinematicWorld(_facing(scene, -120)).task_state(), t=t)
    for memory in (0.0, 1.2):
        expert = Expert(scene, ExpertConfig(forget_after_s=memory))
        assert expert.act(seen_at)[I["wz"]] < 0 and expert.seen
        for t in (0.2, 0.6, 1.2):                                            # 1.2 s or less out of view
            assert expert.act(lost(t))[I["wz"]] < 0, (memory, t)            # short way: right
        late = expert.act(lost(1.4))
        if memory:
            assert expert.phase == "search" and late[I["wz"]] == pytest.approx(expert.w_max)
            assert late[I["vx"]] == late[I["vy"]] == 0.0
        else:
            assert late[I["wz"]] < 0 and expert.seen


def _walking_out_of_view(states, cmds, scene) -> tuple[int, int]:
    """(walking ticks after the target was first seen, of which with the target out of view)."""
    from quard_sim.tasks.episode_trace import HALF_FOV
    seen, walking, out = False, 0, 0
    for st, c in zip(states, cmds):
        in_view = abs(bearing(st, scene.target.xy)) <= HALF_FOV
        seen |= in_view
        if seen and math.hypot(c[I["vx"]], c[I["vy"]]) > 0.1:
            walking, out = walking + 1, out + (not in_view)
    return walking, out


def test_watching_expert_keeps_the_target_in_view_around_obstacles():
    """watch_target: the expert walks its path crabwise facing the target, so the frames show what
    it walks to; facing along the path it had the target out of view on ~half its walking ticks."""
    totals = {0: [0, 0], 80: [0, 0]}
    for seed in range(8):
        scene = scene_with("go_avoid", seed, speed="quickly", gait="trotting")
        for deg in (0, 80):
            out, cmds, states = rollout(scene, cfg=ExpertConfig(watch_target=math.radians(deg)))
            assert out.status == Status.SUCCESS, (seed, deg, out.detail)
            w, o = _walking_out_of_view(states, cmds, scene)
            totals[deg][0] += w
            totals[deg][1] += o
            if deg:
                assert (cmds[:, I["vx"]] >= -1e-9).all()                  # never walks backwards
                assert (np.abs(cmds[:, I["vy"]]) <= cs.HIGH[I["vy"]] + 1e-9).all()
    assert totals[0][1] / totals[0][0] > 0.25                                # the old expert: often out of view
    assert totals[80][1] / totals[80][0] < 0.02


def test_watching_expert_walks_sideways_at_most_as_fast_as_the_legs_allow():
    scene = scene_with("go_avoid", 3, speed="quickly", gait="trotting")
    expert = Expert(scene, ExpertConfig(watch_target=math.radians(80)))
    st = KinematicWorld(scene).task_state()
    # Target straight ahead, path 70 deg to the left: mostly sideways.
    d = np.array([math.cos(st.yaw + math.radians(70)), math.sin(st.yaw + math.radians(70))])
    vx_w, vy_w, _ = expert._crab(st, d, 1.0, 0.0)
    c, s = math.cos(st.yaw), math.sin(st.yaw)
    vx_b, vy_b = c * vx_w + s * vy_w, -s * vx_w + c * vy_w
    assert vy_b == pytest.approx(cs.HIGH[I["vy"]]) and vx_b > 0
    assert math.degrees(math.atan2(vy_b, vx_b)) == pytest.approx(70)       # the direction is kept
    vx_w, vy_w, _ = expert._crab(st, -d, 1.0, 0.0)                          # path behind: turn first
    assert vx_w == vy_w == 0.0


def test_tracking_stop_expert_steps_to_the_side_the_ball_is_on_and_holds_its_heading():
    """stop_track_gain: the sidestep follows where the ball is now (one frame tells it), not
    where the ball will be; the heading found when first facing the ball is kept."""
    cfg = ExpertConfig(stop_track_gain=2.0)
    stopped = tracked = 0
    for seed in range(10):
        scene = make_scene("stop", seed)
        world, expert, check = KinematicWorld(scene), Expert(scene, cfg), TaskCheck(scene)
        while True:
            st = world.task_state()
            cmd = expert.act(st)
            st.terminate = bool(cmd[I["terminate"]] > 0.5)
            if (out := check.update(st)).done:
                break
            if expert.phase == "track":
                tracked += 1
                side = -math.sin(st.yaw) * (st.ball_xy[0] - st.base_xy[0]) + math.cos(st.yaw) * (st.ball_xy[1] - st.base_xy[1])
                if abs(side) > 0.05:   # the ball clearly left or right of the robot's axis
                    assert np.sign(cmd[I["vy"]]) == np.sign(side), (seed, side, cmd[I["vy"]])
                assert abs(math.remainder(st.yaw - expert.hold_yaw, math.tau)) < math.radians(10)
                assert abs(cmd[I["vx"]]) < 1e-9
            world.step(cmd, 0.2)
        stopped += out.status == Status.SUCCESS
    assert tracked > 50
    assert stopped >= 6     # more than standing still stops (test_standing_still_rarely_stops_the_ball)


def test_looking_stop_expert_stands_facing_the_found_ball_before_it_intercepts():
    """stop_look: for that long after the search ends the expert only turns to face the ball,
    then intercepts as before; without it the first move after the search is a step."""
    stopped = 0
    for seed in range(8):
        scene = make_scene("stop", seed)
        phases, plain = [], []
        out, cmds, _ = rollout(scene, cfg=ExpertConfig(stop_look=0.4), phases=phases)
        stopped += out.status == Status.SUCCESS
        first = next(i for i, p in enumerate(phases) if p != "search")
        assert phases[first:first + 2] == ["look", "look"], phases     # 0.4 s at 5 Hz
        assert "look" not in phases[first + 2:] and "search" not in phases[first:]
        assert not cmds[first:first + 2, [I["vx"], I["vy"]]].any()      # turning to face it at most
        rollout(scene, phases=plain)
        assert "look" not in plain
    assert stopped >= 5


def test_holding_look_keeps_the_heading_once_the_ball_is_faced():
    """stop_look_hold: the look still starts by turning to face the ball, but once faced the robot
    stands still, turn included, until the look ends (the plain look keeps re-centring it)."""
    stopped, turned_plain = 0, 0
    for seed in range(8):
        scene = make_scene("stop", seed)
        for hold in (True, False):
            phases = []
            out, cmds, _ = rollout(scene, cfg=ExpertConfig(stop_look=1.2, stop_look_hold=hold), phases=phases)
            look = [i for i, p in enumerate(phases) if p == "look"]
            assert len(look) == 6 and not cmds[look][:, [I["vx"], I["vy"]]].any()
            wz = cmds[look, I["wz"]]
            faced = next((k for k, w in enumerate(wz) if w == 0.0), len(wz))
            if hold:
                stopped += out.status == Status.SUCCESS
                assert not wz[faced:].any(), wz
            else:
                turned_plain += bool(wz[faced:].any())
    assert stopped >= 4 and turned_plain >= 1


def test_bang_bang_stop_expert_steps_at_one_speed_per_axis_and_still_stops_balls():
    """stop_bang_bang: while it intercepts, each body-frame velocity is 0 or +-the speed word's
    (clamped to the command's range), so a sidestep is one vy value; it stops about as many balls."""
    from low_level_ctrl import command_space as cs

    stopped, plain_stopped, sidesteps, moving = 0, 0, set(), 0
    for seed in range(10):
        scene = make_scene("stop", seed)
        v = min(V.SPEED_WORDS[scene.spec.speed], cs.HIGH[I["vy"]])
        phases = []
        out, cmds, _ = rollout(scene, cfg=ExpertConfig(stop_bang_bang=0.3), phases=phases)
        stopped += out.status == Status.SUCCESS
        plain_stopped += rollout(scene)[0].status == Status.SUCCESS
        for p, c in zip(phases, cmds):
            if p != "intercept":
                continue
            # (backing up while turning is cut to the gait's max_backward, ExpertConfig)
            for k, cap in ((I["vx"], V.SPEED_WORDS[scene.spec.speed]), (I["vy"], v)):
                assert min(abs(c[k]), abs(abs(c[k]) - cap)) < 1e-6 or (k == I["vx"] and c[k] < 0), (seed, c[k])
            if abs(c[I["vy"]]) > 0:
                moving += 1
                sidesteps.add((scene.spec.speed, round(float(c[I["vy"]]), 6)))
    assert moving > 20
    assert len(sidesteps) <= 2 * len(V.SPEED_WORDS)            # one value per side and speed word
    assert stopped >= plain_stopped - 2 and stopped >= 5


def test_pursuing_stop_expert_walks_at_the_ball_it_sees_and_never_intercepts():
    """stop_pursue: every pursuing command heads at where the ball is now (its bearing, which one
    frame shows), turning towards it; the interception's look-ahead goal is never used."""
    pursued, stopped = 0, 0
    for seed in range(10):
        scene = make_scene("stop", seed)
        phases = []
        out, cmds, states = rollout(scene, cfg=ExpertConfig(stop_pursue=True), phases=phases)
        stopped += out.status == Status.SUCCESS
        assert "intercept" not in phases
        for p, c, st in zip(phases, cmds, states):
            if p != "pursue" or math.hypot(c[I["vx"]], c[I["vy"]]) < 1e-6:
                continue
            pursued += 1
            b = bearing(st, st.ball_xy)
            assert abs(math.remainder(math.atan2(c[I["vy"]], c[I["vx"]]) - b, math.tau)) < math.radians(2), (seed, b)
            if abs(b) > ExpertConfig().face_tol:
                assert np.sign(c[I["wz"]]) == np.sign(b)
    assert pursued > 50
    assert stopped >= 8      # kinematic balls; in MuJoCo 40 % of 40 (the interception 82.5 %)
