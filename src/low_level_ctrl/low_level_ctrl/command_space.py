"""The 12-d high-level command: field order, safe ranges, gaits, clamping.

This module is the single source of truth for the command vector of
../shared/SPEC.md (walk-these-ways command space, paper order).  It imports
no ROS: ``to_vector`` / ``from_vector`` work on anything with the named
attributes, e.g. a ``quard_msgs.msg.HighLevelCommand``.
"""
from __future__ import annotations

import math
from typing import Any, Iterable

import numpy as np

FIELDS: tuple[str, ...] = (
    "vx", "vy", "wz", "theta1", "theta2", "theta3", "frequency",
    "body_height", "pitch", "foot_width", "foot_height", "terminate",
)
DIM = len(FIELDS)
INDEX = {name: i for i, name in enumerate(FIELDS)}

# Safe ranges, SPEC order.  The controller never sees anything outside them.
LOW = np.array([-1.0, -0.6, -1.5, 0.0, 0.0, 0.0, 1.5, -0.25, -0.4, 0.10, 0.03, 0.0])
HIGH = np.array([2.0, 0.6, 1.5, 1.0, 1.0, 1.0, 4.0, 0.15, 0.4, 0.45, 0.35, 1.0])

# Gait phase offsets (theta1, theta2, theta3) as in walk-these-ways.
GAITS: dict[str, tuple[float, float, float]] = {
    "trot": (0.5, 0.0, 0.0),
    "pronk": (0.0, 0.0, 0.0),
    "bound": (0.0, 0.5, 0.0),
    "pace": (0.0, 0.0, 0.5),
}

# A standing robot: zero velocity, trot phases, nominal posture.
STAND = np.array([0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 2.0, 0.0, 0.0, 0.25, 0.08, 0.0])


class InvalidCommand(ValueError):
    """A command that must not reach the robot (NaN, inf, wrong size)."""


def validate(vec: Iterable[float]) -> np.ndarray:
    """Return ``vec`` as a float array, raising InvalidCommand if it is unusable."""
    arr = np.asarray(list(vec) if not isinstance(vec, np.ndarray) else vec, dtype=float)
    if arr.shape != (DIM,):
        raise InvalidCommand(f"command must have {DIM} values, got shape {arr.shape}")
    bad = [FIELDS[i] for i in np.flatnonzero(~np.isfinite(arr))]
    if bad:
        raise InvalidCommand(f"non-finite command fields: {', '.join(bad)}")
    return arr


def clamp(vec: Iterable[float]) -> np.ndarray:
    """Validate and clip every field to its safe range; terminate becomes 0 or 1."""
    arr = np.clip(validate(vec), LOW, HIGH)
    arr[INDEX["terminate"]] = 1.0 if arr[INDEX["terminate"]] >= 0.5 else 0.0
    return arr


def to_vector(msg: Any) -> np.ndarray:
    """Read the 12 named fields of a message-like object into an array (unclamped)."""
    return np.array([float(getattr(msg, f)) for f in FIELDS])


def from_vector(vec: Iterable[float], msg: Any, clamp_first: bool = True) -> Any:
    """Write a 12-vector into the named fields of ``msg`` and return it."""
    arr = clamp(vec) if clamp_first else validate(vec)
    for name, value in zip(FIELDS, arr):
        setattr(msg, name, float(value))
    return msg


def gait_of(vec: Iterable[float], tol: float = 0.15) -> str | None:
    """Name the gait whose phase offsets are nearest to the command's, or None."""
    arr = np.asarray(vec, dtype=float)
    phases = arr[INDEX["theta1"]:INDEX["theta3"] + 1]
    best, dist = None, math.inf
    for name, ref in GAITS.items():
        d = float(np.max(np.abs(phases - np.array(ref))))
        if d < dist:
            best, dist = name, d
    return best if dist <= tol else None


def stand(like: np.ndarray | None = None, terminate: bool = False) -> np.ndarray:
    """A stand command; keeps the posture fields of ``like`` when given."""
    out = STAND.copy()
    out[INDEX["terminate"]] = 1.0 if terminate else 0.0
    if like is not None:
        like = clamp(like)
        out[INDEX["body_height"]:INDEX["foot_height"] + 1] = like[INDEX["body_height"]:INDEX["foot_height"] + 1]
    return out
