"""StateSync: a control tick only on both halves of one instant's state, at most once a period."""
import numpy as np
import pytest

from low_level_ctrl.state_sync import StateSync

Q, DQ = np.arange(12.0), np.zeros(12)


def test_a_tick_needs_the_trunk_and_the_joints_of_the_same_instant():
    sync = StateSync(period=0.01)
    assert sync.add_base(0.0, "base0") is None          # joints of t=0 not here yet
    t, base, q, dq = sync.add_joints(0.0, Q, DQ)
    assert (t, base) == (0.0, "base0") and q is Q and dq is DQ
    # joints first this time, and a trunk state of another instant does not complete it
    assert sync.add_joints(0.01, Q + 1, DQ) is None
    assert sync.add_base(0.008, "old") is None
    t, base, q, _ = sync.add_base(0.01, "base1")
    assert (t, base) == (0.01, "base1") and q[0] == 1.0


def test_each_instant_ticks_once_and_faster_state_is_thinned_to_the_period():
    sync = StateSync(period=0.01)
    ticks = []
    for k in range(11):                      # state at 500 Hz for 20 ms
        t = k * 0.002
        sync.add_base(t, k)
        out = sync.add_joints(t, Q, DQ)
        if out is not None:
            ticks.append(round(out[0], 6))
        assert sync.add_joints(t, Q, DQ) is None   # a repeated message never ticks twice
    assert ticks == [0.0, 0.01, 0.02]


def test_state_at_the_control_rate_ticks_on_every_instant_despite_float_stamps():
    sync = StateSync(period=1 / 100)
    n = 0
    for k in range(100):
        t = k * 0.01 + 1e-9 * (-1) ** k      # nanosecond rounding of ROS stamps
        sync.add_joints(t, Q, DQ)
        n += sync.add_base(t, None) is not None
    assert n == 100


def test_a_simulator_clock_that_restarts_lower_is_followed():
    sync = StateSync(period=0.01)
    sync.add_base(5.0, "a")
    assert sync.add_joints(5.0, Q, DQ) is not None
    sync.add_base(0.0, "b")
    assert sync.add_joints(0.0, Q, DQ)[1] == "b"


def test_after_a_reset_the_next_state_ticks_at_once():
    sync = StateSync(period=0.01)
    sync.add_base(2.004, "old")
    assert sync.add_joints(2.004, Q, DQ) is not None
    sync.reset()                                  # a new episode's robot, its first state 2 ms later
    sync.add_base(2.006, "new")
    assert sync.add_joints(2.006, Q, DQ)[1] == "new"


def test_a_period_must_be_positive():
    with pytest.raises(ValueError):
        StateSync(period=0.0)
