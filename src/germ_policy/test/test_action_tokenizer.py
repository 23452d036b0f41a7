import numpy as np
import pytest

from germ_policy import action_tokenizer as tok
from low_level_ctrl import command_space as cs


def test_round_trip_is_within_half_a_bin():
    rng = np.random.default_rng(0)
    vecs = rng.uniform(cs.LOW, cs.HIGH, size=(500, cs.DIM))
    vecs[:, tok.TERMINATE] = rng.integers(0, 2, 500)
    back = tok.decode(tok.encode(vecs))
    assert back.shape == vecs.shape
    assert np.all(np.abs(back - vecs) <= tok.bin_width() / 2 + 1e-9)


def test_range_ends_and_terminate_bins():
    assert np.all(tok.encode(cs.LOW)[:-1] == 0)
    assert np.all(tok.encode(cs.HIGH)[:-1] == tok.NUM_BINS - 1)
    stop = cs.STAND.copy()
    stop[tok.TERMINATE] = 1.0
    assert tok.encode(stop)[tok.TERMINATE] == tok.NUM_BINS - 1
    assert tok.encode(cs.STAND)[tok.TERMINATE] == 0
    assert tok.decode(tok.encode(stop))[tok.TERMINATE] == 1.0


def test_out_of_range_is_clipped_not_wrapped():
    far = cs.HIGH + 10.0
    assert np.all(tok.encode(far)[:-1] == tok.NUM_BINS - 1)
    assert np.all(tok.encode(cs.LOW - 10.0)[:-1] == 0)


def test_bad_input_raises_clear_errors():
    with pytest.raises(cs.InvalidCommand):
        tok.encode(np.full(cs.DIM, np.nan))
    with pytest.raises(cs.InvalidCommand):
        tok.encode(np.zeros(5))
    with pytest.raises(tok.InvalidBins):
        tok.decode(np.full(cs.DIM, 256))
    with pytest.raises(tok.InvalidBins):
        tok.decode(np.full(cs.DIM, 1.5))
    with pytest.raises(tok.InvalidBins):
        tok.decode(np.zeros(3, dtype=int))


def test_snap_to_grid_pools_the_velocities_and_keeps_the_rest():
    rng = np.random.default_rng(1)
    bins = rng.integers(0, tok.NUM_BINS, size=(2000, cs.DIM))
    bins[:, tok.TERMINATE] = rng.choice([0, tok.NUM_BINS - 1], 2000)
    snapped = tok.snap_to_grid(bins)
    vel = sorted(tok.VELOCITY_GRID)
    others = [d for d in range(cs.DIM) if d not in tok.VELOCITY_GRID]
    assert np.array_equal(snapped[:, others], bins[:, others])
    values = tok.decode(snapped)
    for d, step in tok.VELOCITY_GRID.items():
        # every value is a multiple of the step (within half a bin) and the nearest one
        assert np.allclose(values[:, d] / step, np.rint(values[:, d] / step), atol=tok.bin_width()[d] / step)
        assert np.all(np.abs(values[:, d] - tok.decode(bins)[:, d]) <= step / 2 + tok.bin_width()[d])
    assert [len(np.unique(snapped[:, d])) for d in vel] == [31, 13, 21]    # 3 m/s, 1.2 m/s, 3 rad/s ranges
    assert np.array_equal(tok.snap_to_grid(snapped), snapped)              # idempotent
    # the commands the expert repeats stay in their bins: standing, the speed words, the search turn
    stand = tok.encode(cs.STAND)
    assert np.array_equal(tok.snap_to_grid(stand), stand)
    for vx in (0.3, 0.6, 1.0):
        cmd = cs.STAND.copy()
        cmd[cs.INDEX["vx"]], cmd[cs.INDEX["wz"]] = vx, 1.2
        assert np.array_equal(tok.snap_to_grid(tok.encode(cmd)), tok.encode(cmd))
    with pytest.raises(ValueError, match="step"):
        tok.snap_to_grid(bins, {cs.INDEX["vy"]: 0.0})
