"""The episode trace: in-view share, spinning share and distances from crafted ticks."""
import math

import numpy as np

from low_level_ctrl import command_space as cs
from quard_sim.tasks.episode_trace import HALF_FOV, EpisodeTrace
from quard_sim.tasks.scenes import make_scene
from quard_sim.tasks.success import TaskState

I = cs.INDEX


def cmd(vx=0.0, wz=0.0):
    c = cs.stand()
    c[I["vx"]], c[I["vy"]], c[I["wz"]] = vx, 0.0, wz
    return c


def at(obj_xy, dist, bearing_to_target):
    """Robot ``dist`` m west of the object, heading so that the object is at ``bearing_to_target``."""
    return TaskState(t=0.0, base_xy=(obj_xy[0] - dist, obj_xy[1]), yaw=-bearing_to_target)


def test_a_robot_spinning_on_the_spot_sees_its_target_only_inside_the_camera_view():
    scene = make_scene("go_to", 3)
    tgt = scene.target
    trace = EpisodeTrace(scene)
    angles = np.linspace(-math.pi, math.pi, 72, endpoint=False)
    for k, b in enumerate(angles):
        s = at(tgt.xy, 2.0, b)
        s.t = 0.2 * k
        trace.add_tick(s, cmd(wz=0.9))
    out = trace.summary()
    assert out["spin_frac"] == 1.0
    assert abs(out["in_view_frac"] - (2 * HALF_FOV) / (2 * math.pi)) < 2 / 72
    # first in view: the first angle inside the half view
    first = next(k for k, b in enumerate(angles) if abs(b) <= HALF_FOV)
    assert out["first_seen_s"] == round(0.2 * first, 2)
    assert out["min_dist_m"] == round(2.0 - tgt.half, 2) == out["final_dist_m"]


def test_walking_is_not_spinning_and_distances_follow_the_robot():
    scene = make_scene("go_to", 3)
    tgt = scene.target
    trace = EpisodeTrace(scene)
    for d in (3.0, 2.0, 1.0, 1.5):
        trace.add_tick(at(tgt.xy, d, 0.0), cmd(vx=0.5, wz=0.5))
    trace.add_tick(at(tgt.xy, 1.5, 0.0), cmd(wz=0.1))    # a slow correction, not a spin
    out = trace.summary()
    assert out["spin_frac"] == 0.0 and out["in_view_frac"] == 1.0 and out["first_seen_s"] == 0.0
    assert out["min_dist_m"] == round(1.0 - tgt.half, 2) and out["final_dist_m"] == round(1.5 - tgt.half, 2)


def test_the_stop_family_measures_to_the_ball_and_an_empty_trace_has_no_distances():
    scene = make_scene("stop", 5)
    trace = EpisodeTrace(scene)
    assert trace.summary()["min_dist_m"] is None
    s = TaskState(t=0.0, base_xy=(0.0, 0.0), yaw=0.0, ball_xy=(3.0, 4.0))
    trace.add_tick(s, cmd())
    assert trace.summary()["min_dist_m"] == 5.0
    assert trace.summary()["in_view_frac"] == 0.0 and trace.summary()["first_seen_s"] is None


def test_go_avoid_records_the_closest_approach_to_the_obstacle_and_go_to_none():
    scene = make_scene("go_avoid", 3)
    obs = scene.by_role("obstacle")[0]
    trace = EpisodeTrace(scene)
    for d in (2.0, 0.6, 1.2):                           # west of the obstacle, walking past it
        trace.add_tick(at(obs.xy, d, 0.0), cmd(vx=0.5))
    assert trace.summary()["obstacle_m"] == round(0.6 - obs.half, 2)
    plain = EpisodeTrace(make_scene("go_to", 3))
    plain.add_tick(TaskState(t=0.0, base_xy=(0.0, 0.0), yaw=0.0), cmd())
    assert "obstacle_m" not in plain.summary()


def test_visible_counts_only_the_ticks_the_camera_shows_the_target():
    """go_avoid from its start, facing the target: in view (the bearing) but hidden behind the
    obstacle (the segmentation render); with the obstacle gone it is visible."""
    import dataclasses

    from quard_sim.world import World

    scene = make_scene("go_avoid", 3)
    x, y, _ = scene.robot_start
    tx, ty = scene.target.xy
    start = TaskState(t=0.0, base_xy=(x, y), yaw=math.atan2(ty - y, tx - x))
    for objects, visible in ((scene.objects, 0.0), ([scene.target], 1.0)):
        shown = dataclasses.replace(scene, objects=objects)
        with World(add_objects=shown.add_to_spec) as w:
            w.reset((x, y, start.yaw))
            trace = EpisodeTrace(shown, pixels_of=w.head_pixels_of)
            trace.add_tick(start, cmd())
        s = trace.summary()
        assert s["in_view_frac"] == 1.0 and s["visible_frac"] == visible
    assert "visible_frac" not in EpisodeTrace(scene).summary()
