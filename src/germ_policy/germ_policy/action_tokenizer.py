"""The 12-d command <-> 256 bins per dimension (the policy's action tokens).

Bins are uniform over ``command_space.LOW .. HIGH`` (the single source of
truth for the ranges): bin 0 is LOW, bin NUM_BINS-1 is HIGH.  ``terminate``
is binary: it tokenises to bin 0 (continue) or bin NUM_BINS-1 (stop) and
decodes back by thresholding at the middle bin.

Works on one command ``[12]`` or a batch ``[..., 12]``.
"""
from __future__ import annotations

import numpy as np
from low_level_ctrl import command_space as cs

NUM_BINS = 256
DIM = cs.DIM
TERMINATE = cs.INDEX["terminate"]

_LOW = cs.LOW.astype(np.float64)
_SPAN = (cs.HIGH - cs.LOW).astype(np.float64)


class InvalidBins(ValueError):
    """Bins that are not integers in [0, NUM_BINS) or have the wrong shape."""


def _as_batch(arr: np.ndarray, what: str) -> np.ndarray:
    if arr.ndim == 0 or arr.shape[-1] != DIM:
        raise (InvalidBins if what == "bins" else cs.InvalidCommand)(
            f"{what} must have shape [..., {DIM}], got {arr.shape}")
    return arr


def encode(vec12) -> np.ndarray:
    """Command(s) ``[..., 12]`` -> int64 bins ``[..., 12]`` (values are clipped to range)."""
    arr = _as_batch(np.asarray(vec12, dtype=np.float64), "command")
    if not np.all(np.isfinite(arr)):
        raise cs.InvalidCommand("command contains NaN or inf")
    frac = np.clip((arr - _LOW) / _SPAN, 0.0, 1.0)
    bins = np.rint(frac * (NUM_BINS - 1)).astype(np.int64)
    # terminate is a flag, not a quantity: only the two end bins are used.
    bins[..., TERMINATE] = np.where(arr[..., TERMINATE] >= 0.5, NUM_BINS - 1, 0)
    return bins


def decode(bins12) -> np.ndarray:
    """Bins ``[..., 12]`` -> float command(s) ``[..., 12]`` inside the safe ranges."""
    raw = np.asarray(bins12)
    _as_batch(raw, "bins")
    if not np.issubdtype(raw.dtype, np.integer):
        if not np.all(np.isfinite(raw)) or np.any(raw != np.rint(raw)):
            raise InvalidBins("bins must be integers")
    bins = raw.astype(np.int64)
    if bins.min(initial=0) < 0 or bins.max(initial=0) >= NUM_BINS:
        raise InvalidBins(f"bins must lie in [0, {NUM_BINS}), got {bins.min()}..{bins.max()}")
    vec = _LOW + bins.astype(np.float64) / (NUM_BINS - 1) * _SPAN
    vec[..., TERMINATE] = (bins[..., TERMINATE] >= NUM_BINS // 2).astype(np.float64)
    return vec


def valid_bins() -> np.ndarray:
    """bool [12, NUM_BINS]: the bins each dim can take (terminate: only the two end bins)."""
    mask = np.ones((DIM, NUM_BINS), bool)
    mask[TERMINATE, 1:-1] = False
    return mask


def bin_width() -> np.ndarray:
    """Width of one bin per dimension, in the command's units (terminate: 1)."""
    w = _SPAN / (NUM_BINS - 1)
    w[TERMINATE] = 1.0
    return w


# Value steps of ``snap_to_grid`` (command units): vx and vy in 0.1 m/s, wz in 0.15 rad/s, so the
# speed words' cruise speeds (0.3 / 0.6 / 1.0 m/s) and turn rates (0.6 / 0.9 / 1.2 rad/s) and 0 lie on it.
VELOCITY_GRID = {cs.INDEX["vx"]: 0.1, cs.INDEX["vy"]: 0.1, cs.INDEX["wz"]: 0.15}


def snap_to_grid(bins12, grid: dict[int, float] | None = None) -> np.ndarray:
    """Bins ``[..., 12]`` with the dims of ``grid`` moved to the bin of the nearest multiple of its step.

    Why: the expert's continuous turns and sidesteps fall on many bins with a sample or two each,
    and the Q-loss's conservative term holds each such bin near 0 on all the similar samples
    that did not take it (docs/results.md, thirtieth session); on a coarse grid they pool.
    """
    grid = VELOCITY_GRID if grid is None else grid
    vec = decode(bins12)
    for d, step in grid.items():
        if not step > 0:
            raise ValueError(f"grid step of dim {d} must be > 0, got {step}")
        vec[..., d] = np.rint(vec[..., d] / step) * step
    out = encode(vec)
    keep = [d for d in range(DIM) if d not in grid]
    out[..., keep] = np.asarray(bins12)[..., keep]     # the other dims exactly as they were
    return out
