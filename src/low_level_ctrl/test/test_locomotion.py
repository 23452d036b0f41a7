"""Locomotion wrapper: clamping, rejection of bad commands, stale command -> stand."""
from types import SimpleNamespace

import numpy as np
import pytest

from low_level_ctrl import command_space as cs
from low_level_ctrl.gait_controller import GaitController
from low_level_ctrl.leg_kinematics import feet_fk
from low_level_ctrl.locomotion import Locomotion


def _state(vx=0.0):
    return SimpleNamespace(pos=np.array([0, 0, 0.29]), quat=np.array([1.0, 0, 0, 0]),
                           lin_vel_world=np.array([vx, 0, 0]), ang_vel_body=np.zeros(3))


def _walk(vx=0.5):
    cmd = cs.STAND.copy()
    cmd[cs.INDEX["vx"]] = vx
    return cmd


def test_out_of_range_fields_are_clamped():
    loco = Locomotion()
    cmd = _walk(5.0)
    cmd[cs.INDEX["frequency"]] = 99.0
    cmd[cs.INDEX["terminate"]] = 0.7
    assert loco.set_command(cmd, 0.0) is None
    assert loco.command[cs.INDEX["vx"]] == cs.HIGH[cs.INDEX["vx"]]
    assert loco.command[cs.INDEX["frequency"]] == cs.HIGH[cs.INDEX["frequency"]]
    assert loco.command[cs.INDEX["terminate"]] == 1.0


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_command_is_rejected_and_last_good_kept(bad):
    loco = Locomotion()
    loco.set_command(_walk(0.5), 0.0)
    cmd = _walk(0.5)
    cmd[cs.INDEX["wz"]] = bad
    reason = loco.set_command(cmd, 0.1)
    assert isinstance(reason, str) and "wz" in reason
    assert loco.last_error == reason
    assert np.array_equal(loco.command, cs.clamp(_walk(0.5)))
    q = loco.step(_state(), np.zeros(12), np.zeros(12), 0.1)
    assert q.shape == (12,) and np.all(np.isfinite(q))


def test_wrong_size_and_type_are_rejected():
    loco = Locomotion()
    assert "12" in loco.set_command(np.zeros(5), 0.0)
    assert loco.set_command("fast please", 0.0) is not None
    assert loco.command_time is None            # nothing valid arrived: robot stands
    assert np.array_equal(loco.active_command(0.0), cs.STAND)


def test_stale_command_becomes_stand_keeping_posture():
    loco = Locomotion()
    cmd = _walk(1.0)
    cmd[cs.INDEX["body_height"]] = -0.05
    loco.set_command(cmd, 1.0)
    assert not loco.is_stale(1.4)
    assert loco.active_command(1.4)[cs.INDEX["vx"]] == 1.0
    assert loco.is_stale(1.51)
    stale = loco.active_command(1.6)
    assert np.all(stale[:3] == 0.0)
    assert stale[cs.INDEX["body_height"]] == -0.05


def test_terminate_makes_the_robot_stand():
    loco = Locomotion()
    cmd = _walk(1.0)
    cmd[cs.INDEX["wz"]] = 0.8
    cmd[cs.INDEX["terminate"]] = 1.0
    loco.set_command(cmd, 0.0)
    active = loco.active_command(0.1)
    assert np.all(active[:3] == 0.0) and active[cs.INDEX["terminate"]] == 1.0
    cmd[cs.INDEX["terminate"]] = 0.0           # a later command without it walks again
    loco.set_command(cmd, 0.2)
    assert loco.active_command(0.3)[cs.INDEX["vx"]] == 1.0


def test_stand_command_gives_the_nominal_stance():
    """At a stand the feet sit under the hips at the commanded height."""
    ctrl = GaitController()
    for k in range(20):
        q = ctrl.compute(cs.STAND, _state(), np.zeros(12), np.zeros(12), 0.01 * k)
    feet = feet_fk(q)
    assert np.allclose(feet[:, 0], ctrl.geo.hip_pos[:, 0], atol=0.02)
    # stance width: 0.25 m between left and right feet (before the weight-bearing offset)
    assert np.allclose(np.abs(feet[:, 1]), 0.125, atol=0.02)
    assert np.all(feet[:, 2] < -0.2)


def test_velocity_ramps_instead_of_jumping():
    ctrl = GaitController()
    for k in range(50):
        ctrl.compute(_walk(1.5), _state(), np.zeros(12), np.zeros(12), 0.01 * k)
    # 0.5 s at <= 1 m/s^2 (and only once the feet step) cannot reach 1.5 m/s
    assert 0.0 < ctrl.v_ref[0] < 0.5 + 1e-9


def _run_open_loop(ctrl, cmd, seconds, vx_meas=0.0):
    q = None
    for k in range(int(seconds * 100)):
        q = ctrl.compute(cmd, _state(vx_meas), np.zeros(12), np.zeros(12), 0.01 * k)
    return q


def test_frequency_floors():
    # long strides: 1.5 m/s at 2 Hz would need 0.375 m per stance; the clock speeds up
    ctrl = GaitController()
    _run_open_loop(ctrl, _walk(1.5), 3.0, vx_meas=1.5)
    v_eff = float(np.hypot(*(ctrl.v_ref + ctrl.v_int)[:2]))
    assert v_eff > 1.0
    assert ctrl.frequency == pytest.approx(v_eff * ctrl.gait.duty / ctrl.cfg.max_stride)
    # pace has no diagonal support: stepped at >= 3.5 Hz whatever was asked
    cmd = _walk(0.3)
    cmd[cs.INDEX["theta1"]:cs.INDEX["theta3"] + 1] = cs.GAITS["pace"]
    ctrl = GaitController()
    _run_open_loop(ctrl, cmd, 2.0, vx_meas=0.3)
    assert ctrl.frequency == pytest.approx(ctrl.cfg.unbalanced_min_frequency)
    # a plain trot keeps the commanded frequency
    ctrl = GaitController()
    _run_open_loop(ctrl, _walk(0.3), 1.0, vx_meas=0.3)
    assert ctrl.frequency == pytest.approx(cs.STAND[cs.INDEX["frequency"]])


def _gait(cmd, gait):
    cmd = cmd.copy()
    cmd[cs.INDEX["theta1"]:cs.INDEX["theta3"] + 1] = cs.GAITS[gait]
    return cmd


def test_pronk_speed_is_capped():
    ctrl = GaitController()
    _run_open_loop(ctrl, _gait(_walk(1.0), "pronk"), 3.0, vx_meas=0.6)
    assert ctrl.v_ref[0] == pytest.approx(ctrl.cfg.flight_max_speed)
    # sideways the cap is lower (hops sideways tip over at 0.45 m/s)
    cmd = _gait(_walk(0.0), "pronk")
    cmd[cs.INDEX["vy"]] = -0.6
    ctrl = GaitController()
    _run_open_loop(ctrl, cmd, 3.0)
    assert ctrl.v_ref[1] == pytest.approx(-ctrl.cfg.flight_max_lateral)
    # a trot is not capped
    cmd = _walk(0.0)
    cmd[cs.INDEX["vy"]] = -0.6
    ctrl = GaitController()
    _run_open_loop(ctrl, cmd, 3.0)
    assert ctrl.v_ref[1] == pytest.approx(-0.6)


def test_duty_factor_follows_the_gait_at_a_bounded_rate():
    ctrl = GaitController()
    _run_open_loop(ctrl, _walk(0.3), 1.0, vx_meas=0.3)
    assert ctrl.gait.duty == pytest.approx(ctrl.cfg.duty)            # trot keeps its duty
    for gait in ("pace", "bound", "pronk"):
        ctrl = GaitController()
        _run_open_loop(ctrl, _gait(_walk(0.3), gait), 0.2, vx_meas=0.3)
        assert ctrl.cfg.duty < ctrl.gait.duty < ctrl.cfg.unbalanced_duty   # still ramping
        _run_open_loop(ctrl, _gait(_walk(0.3), gait), 1.5, vx_meas=0.3)
        assert ctrl.gait.duty == pytest.approx(ctrl.cfg.unbalanced_duty)
    ctrl.reset()
    assert ctrl.gait.duty == ctrl.cfg.duty


def test_stance_width_is_kept_in_the_stable_band():
    ctrl = GaitController()
    cmd = cs.STAND.copy()
    cmd[cs.INDEX["foot_width"]] = cs.LOW[cs.INDEX["foot_width"]]
    feet = ctrl._nominal_feet(cmd)
    assert feet[0, 1] - feet[1, 1] == pytest.approx(ctrl.cfg.min_foot_width)


def test_a_new_episode_starts_the_controller_afresh():
    """locomotion_node calls start_episode on each new /episode/status id: what the controller
    integrated while walking (or after a fall) in one episode must not act on the next."""
    loco = Locomotion()
    assert loco.start_episode("ep-1")
    fresh = loco.step(_state(), np.zeros(12), np.zeros(12), 0.0).copy()
    for k in range(100):   # 1 s walking while the robot does not move: integrators wind up
        loco.set_command(_walk(1.0), 0.01 * k)
        loco.step(_state(), np.zeros(12), np.zeros(12), 0.01 * k)
    assert np.abs(loco.controller.v_int).max() > 0 and loco.controller.v_ref[0] > 0
    assert not loco.start_episode("ep-1") and loco.controller.v_ref[0] > 0   # same episode: kept
    assert loco.start_episode("ep-2")
    assert np.all(loco.controller.v_int == 0) and np.all(loco.controller.v_ref == 0)
    assert np.allclose(loco.command, cs.STAND) and loco.command_time is None
    np.testing.assert_allclose(loco.step(_state(), np.zeros(12), np.zeros(12), 0.0), fresh)


def test_a_command_that_overtook_the_new_episode_status_is_kept():
    """The driver's first command of an episode can reach locomotion_node before the episode's
    status does; wiping it there left the robot standing until the next command (0.2 s)."""
    loco = Locomotion()
    loco.start_episode("ep-1", 0.0)
    loco.set_command(_walk(1.0), 4.99)           # the old episode's last command
    assert loco.start_episode("ep-2", 5.0)
    assert loco.command_time is None             # ... is not the new episode's
    loco.set_command(_walk(0.5), 7.02)           # the new episode's first, before its status
    assert loco.start_episode("ep-3", 7.0)
    assert loco.command_time == 7.02 and loco.command[cs.INDEX["vx"]] == 0.5
    assert np.all(loco.controller.v_ref == 0)    # the controller itself starts afresh
