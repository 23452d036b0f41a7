"""Success checks on crafted states: each family's positive and negative cases."""
import math

import pytest

from quard_sim.tasks.scenes import make_scene
from quard_sim.tasks.success import Status, SuccessConfig, TaskCheck, TaskState


def facing(obj_xy, dist, angle=0.0, **kw) -> TaskState:
    """A still robot ``dist`` m from ``obj_xy`` at world angle ``angle``, facing the object."""
    x, y = obj_xy[0] + dist * math.cos(angle), obj_xy[1] + dist * math.sin(angle)
    kw.setdefault("t", 1.0)
    return TaskState(base_xy=(x, y), yaw=angle + math.pi, **kw)


def test_go_to_success_needs_reach_facing_and_standing_still():
    s = make_scene("go_to", 1)
    tgt = s.target
    chk = TaskCheck(s)
    assert chk.update(facing(tgt.xy, tgt.half + 1.2)).status == Status.RUNNING        # too far
    assert chk.update(facing(tgt.xy, tgt.half + 0.4, speed=0.6)).status == Status.RUNNING   # still walking
    turned = facing(tgt.xy, tgt.half + 0.4)
    turned.yaw += math.radians(60)
    assert chk.update(turned).status == Status.RUNNING                                  # not facing it
    out = chk.update(facing(tgt.xy, tgt.half + 0.4))
    assert out.status == Status.SUCCESS and out.reward == 1.0


def test_go_to_stopping_at_a_distractor_fails():
    s = make_scene("go_to", 1)
    d = s.by_role("distractor")[0]
    out = TaskCheck(s).update(facing(d.xy, d.half + 0.4))
    assert out.status == Status.FAILURE and d.label in out.detail and out.reward == 0.0


def test_go_avoid_touching_the_obstacle_fails_even_at_the_target():
    s = make_scene("go_avoid", 4)
    obs = s.by_role("obstacle")[0]
    chk = TaskCheck(s)
    assert chk.update(facing(obs.xy, obs.half + 0.3)).status == Status.RUNNING     # near is fine
    out = chk.update(facing(s.target.xy, s.target.half + 0.4, touching=frozenset({obs.body})))
    assert out.status == Status.FAILURE and "obstacle" in out.detail
    assert TaskCheck(s).update(facing(s.target.xy, s.target.half + 0.4)).status == Status.SUCCESS


def test_stop_needs_a_touch_and_a_still_ball():
    s = make_scene("stop", 0)
    ball = s.target
    chk = TaskCheck(s)
    robot = (0.0, 0.0)
    near = (0.45, 0.0)
    # A ball lying still next to a robot that never touched it is not a stop.
    assert chk.update(TaskState(t=1, base_xy=robot, yaw=0, ball_xy=near, ball_vel=(0, 0))).status == Status.RUNNING
    # Touched but still rolling: running.
    assert chk.update(TaskState(t=2, base_xy=robot, yaw=0, ball_xy=near, ball_vel=(-0.5, 0),
                                touching=frozenset({ball.body}))).status == Status.RUNNING
    # Later still, next to the robot: success (the touch is remembered).
    out = chk.update(TaskState(t=3, base_xy=robot, yaw=0, ball_xy=near, ball_vel=(0.02, 0)))
    assert out.status == Status.SUCCESS


def test_stop_ball_rolling_past_fails():
    s = make_scene("stop", 0)
    chk = TaskCheck(s)
    ahead = TaskState(t=1, base_xy=(0, 0), yaw=0, ball_xy=(2.0, 0), ball_vel=(-0.6, 0))
    assert chk.update(ahead).status == Status.RUNNING                      # still coming
    past = TaskState(t=4, base_xy=(0, 0), yaw=0, ball_xy=(-1.5, 0), ball_vel=(-0.6, 0))
    out = chk.update(past)
    assert out.status == Status.FAILURE and "rolled past" in out.detail
    with pytest.raises(ValueError, match="ball"):
        TaskCheck(s).update(TaskState(t=1, base_xy=(0, 0), yaw=0))


def test_distinguish_facing_target_vs_lingering_on_a_wrong_box():
    s = make_scene("distinguish", 3)
    start = s.robot_start[:2]

    def looking_at(obj, t, yaw_rate=0.0):
        yaw = math.atan2(obj.xy[1] - start[1], obj.xy[0] - start[0])
        return TaskState(t=t, base_xy=start, yaw=yaw, yaw_rate=yaw_rate)

    chk = TaskCheck(s)
    wrong = s.others()[0]
    assert chk.update(looking_at(s.target, 1.0, yaw_rate=1.0)).status == Status.RUNNING   # turning past
    assert chk.update(looking_at(wrong, 1.0)).status == Status.RUNNING
    assert chk.update(looking_at(wrong, 2.0)).status == Status.RUNNING                  # < wrong_dwell
    out = chk.update(looking_at(wrong, 1.0 + SuccessConfig().wrong_dwell + 0.1))
    assert out.status == Status.FAILURE and wrong.label in out.detail
    assert TaskCheck(s).update(looking_at(s.target, 1.0)).status == Status.SUCCESS


def _through(s, tunnel, t0=0.0, sideways=0.0):
    """States walking along a tunnel's axis from one end to 1.2 m past the other."""
    c, sn = math.cos(tunnel.yaw), math.sin(tunnel.yaw)
    out = []
    for k, lx in enumerate([-1.5 + 0.2 * i for i in range(16)]):
        x = tunnel.xy[0] + c * lx - sn * sideways
        y = tunnel.xy[1] + sn * lx + c * sideways
        out.append(TaskState(t=t0 + 0.2 * k, base_xy=(x, y), yaw=tunnel.yaw, speed=0.5))
    return out


def test_go_through_the_named_tunnel_succeeds_the_other_fails():
    s = make_scene("go_through", 5)
    target, other = s.by_role("tunnel")
    chk = TaskCheck(s)
    states = [chk.update(st).status for st in _through(s, target)]
    assert Status.SUCCESS in states and states[0] == Status.RUNNING
    chk = TaskCheck(s)
    results = [chk.update(st) for st in _through(s, other)]
    assert results[-1].status == Status.FAILURE and other.label in results[-1].detail
    # Walking past the tunnel's side (not through it) is neither.
    chk = TaskCheck(s)
    assert all(chk.update(st).status == Status.RUNNING for st in _through(s, target, sideways=1.5))


def test_go_through_backing_out_is_not_a_passage():
    s = make_scene("go_through", 5)
    target = s.by_role("tunnel")[0]
    chk = TaskCheck(s)
    walk = _through(s, target)
    in_and_out = walk[:8] + list(reversed(walk[:8]))
    assert all(chk.update(st).status == Status.RUNNING for st in in_and_out)


def test_fall_timeout_and_early_terminate():
    s = make_scene("go_to", 1)
    far = facing(s.target.xy, 3.0)
    assert TaskCheck(s).update(TaskState(t=1, base_xy=far.base_xy, yaw=0, fallen=True)).status == Status.FAILURE
    chk = TaskCheck(s)
    out = chk.update(TaskState(t=chk.timeout + 0.1, base_xy=far.base_xy, yaw=0))
    assert out.status == Status.TIMEOUT and out.reward == 0.0
    # terminate far from the target: the verdict comes after the settle window, and it is a failure
    chk = TaskCheck(s)
    settle = chk.cfg.terminate_settle
    assert chk.update(TaskState(t=1, base_xy=far.base_xy, yaw=0, terminate=True)).status == Status.RUNNING
    assert chk.update(TaskState(t=1 + settle - 0.1, base_xy=far.base_xy, yaw=0)).status == Status.RUNNING
    out = chk.update(TaskState(t=1 + settle, base_xy=far.base_xy, yaw=0))   # the claim is not taken back
    assert out.status == Status.FAILURE and "terminate" in out.detail
    # terminate while still braking in front of the target: success once it stands within the window
    chk = TaskCheck(s)
    near = s.target.half + 0.4
    assert chk.update(facing(s.target.xy, near, t=5.0, speed=0.4, terminate=True)).status == Status.RUNNING
    assert chk.update(facing(s.target.xy, near, t=5.0 + settle / 2, terminate=True)).status == Status.SUCCESS
    # terminate together with success is a success
    out = TaskCheck(s).update(facing(s.target.xy, s.target.half + 0.4, terminate=True))
    assert out.status == Status.SUCCESS
    with pytest.raises(ValueError, match="finite"):
        TaskCheck(s).update(TaskState(t=float("nan"), base_xy=(0, 0), yaw=0))
