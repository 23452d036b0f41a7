"""Left-right mirrored training samples: a second, mirrored scene for every recorded one.

The policies turn the wrong way: on held-out expert steps `germ` never turns right in stop,
and neither model picks the side the ball rolls to more often than a coin flip
(docs/results.md, fourteenth session).  The world is symmetric about the robot's heading:
the head camera sits on the trunk's centre line (``ModelConfig.head_cam_pos``, y = 0), the
objects are symmetric shapes, and the gaits' phase patterns map onto themselves.  So a frame
flipped left-right is the view of the mirrored scene, and the expert's command there is the
recorded one with the lateral velocity and the yaw rate negated (the command ranges of both
are symmetric, so no command leaves its range).  The grounding label's "left" and "right"
swap; "out of view" and "centre" stay.

``distinguish`` is left out by default: a mirrored letter is no letter, or another one (b / d).
"""
from __future__ import annotations

import numpy as np
from low_level_ctrl import command_space as cs

# Families whose scenes stay valid mirrored (see the module docstring).
MIRROR_FAMILIES = ("go_to", "go_avoid", "stop", "go_through")
NEGATED_DIMS = (cs.INDEX["vy"], cs.INDEX["wz"])   # the command dims that change sign
_PLACE_SWAP = np.array([0, 3, 2, 1])                # grounding_labels.PLACES: out, left, centre, right


def mirror_commands(commands) -> np.ndarray:
    """Commands [..., 12] of the mirrored scene: vy and wz negated, the rest unchanged."""
    out = np.array(commands, dtype=np.float64, copy=True)
    if out.ndim == 0 or out.shape[-1] != cs.DIM:
        raise ValueError(f"commands must have shape [..., {cs.DIM}], got {out.shape}")
    out[..., list(NEGATED_DIMS)] *= -1.0
    return out


def mirror_frames(frames: np.ndarray) -> np.ndarray:
    """Images [..., H, W, C] flipped left-right (a view; copy it before handing it to torch)."""
    frames = np.asarray(frames)
    if frames.ndim < 3:
        raise ValueError(f"frames must have shape [..., H, W, C], got {frames.shape}")
    return frames[..., ::-1, :]


def mirror_places(places) -> np.ndarray:
    """Grounding place classes with left and right swapped; UNKNOWN (-1) stays."""
    p = np.asarray(places, dtype=np.int64)
    return np.where(p < 0, p, _PLACE_SWAP[np.clip(p, 0, 3)])
