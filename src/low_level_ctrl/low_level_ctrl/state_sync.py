"""StateSync: pair the trunk and joint state of one instant for a control tick (ROS-free).

locomotion_node gets the robot's state as two topics, /odom (trunk) and
/joint_states (legs), stamped with the simulator's time.  The gait controller
must run on a state of one instant, as the in-process loop does: ticking on a
timer with state held from an older sample (odometry at half the control rate,
say) makes its feedback alias, and a trot turned at a fifth to all of its
commanded yaw rate depending on the phase between the two clocks
(docs/locomotion.md, "Control on fresh state").  So the node ticks when both
halves of a new state have arrived, at most once per control period.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class StateSync:
    period: float              # s: the controller ticks at most this often (1 / rate_hz)
    tolerance: float = 5e-4    # s: stamps this close belong to the same instant

    def __post_init__(self):
        if not self.period > 0:
            raise ValueError(f"period must be > 0, got {self.period}")
        self.base = self.joints = None          # (stamp, value) of the latest of each
        self.last_tick: float | None = None

    def reset(self) -> None:
        """Tick on the next complete state whatever its stamp (a new episode's robot)."""
        self.last_tick = None

    def add_base(self, stamp: float, base) -> tuple | None:
        self.base = (float(stamp), base)
        return self._due()

    def add_joints(self, stamp: float, q, dq) -> tuple | None:
        self.joints = (float(stamp), (q, dq))
        return self._due()

    def _due(self) -> tuple | None:
        """(t, base, q, dq) when a tick is due on the state just completed, else None."""
        if self.base is None or self.joints is None:
            return None
        t = self.base[0]
        if abs(t - self.joints[0]) > self.tolerance:
            return None                          # the other half of this instant is still on its way
        if self.last_tick is not None and t - self.last_tick < self.period - self.tolerance:
            if t >= self.last_tick:
                return None                      # state faster than the control rate: skip this one
            # time went backwards (a restarted simulator): start over
        self.last_tick = t
        q, dq = self.joints[1]
        return t, self.base[1], q, dq
