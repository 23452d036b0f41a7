import csv
import math

import numpy as np
import pytest

from germ_policy import shadow
from low_level_ctrl import command_space as cs

VX, VY, WZ, END = (cs.INDEX[f] for f in ("vx", "vy", "wz", "terminate"))


def _cmds(rows):
    out = np.zeros((len(rows), len(cs.FIELDS)))
    for i, (vx, vy, wz) in enumerate(rows):
        out[i, [VX, VY, WZ]] = vx, vy, wz
    return out


def test_tick_stats_count_direction_holding_and_tolerance_per_phase():
    # the expert sidesteps left on 3 ticks and stands on 1; the policy steps right, left (small), left, and still
    expert = _cmds([(0, 0.4, 0), (0, 0.4, 0), (0, 0.4, 0), (0, 0, 0)])
    policy = _cmds([(0, -0.3, 0), (0, 0.02, 0), (0, 0.35, 0), (0, 0, 0)])
    st = shadow.tick_stats(["intercept"] * 3 + ["brace"], policy, expert)
    vy = st["all"]["vy"]
    assert (vy["n"], vy["moving"], vy["same_way"], vy["still"], vy["held"]) == (4, 3, 1, 1, 1)
    assert vy["within"] == 2                                     # 0.35 of 0.4, and 0 of 0
    assert vy["abs_err"] == pytest.approx(0.7 + 0.38 + 0.05)
    g = shadow.figures(st["intercept"]["vy"])
    assert g["same_way"] == pytest.approx(1 / 3) and math.isnan(g["held"])   # it never stands in intercept
    assert math.isnan(g["corr"])                                 # the expert's vy does not vary there
    assert st["brace"]["vy"]["n"] == 1 and st["brace"]["vx"]["held"] == 1


def test_merged_sums_equal_the_stats_of_the_joined_episodes():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(7, 12)), rng.normal(size=(5, 12))
    ea, eb = a + rng.normal(scale=0.3, size=a.shape), b * 0.5
    pa, pb = ["walk"] * 4 + ["search"] * 3, ["search"] * 5
    merged = shadow.merge([shadow.tick_stats(pa, a, ea), shadow.tick_stats(pb, b, eb)])
    joined = shadow.tick_stats(pa + pb, np.vstack([a, b]), np.vstack([ea, eb]))
    for ph in ("all", "walk", "search"):
        for f in ("vx", "vy", "wz"):
            assert shadow.figures(merged[ph][f]) == pytest.approx(shadow.figures(joined[ph][f]), nan_ok=True)
    # the correlation is the ordinary one over all ticks
    p, e = np.vstack([a, b])[:, WZ], np.vstack([ea, eb])[:, WZ]
    assert shadow.figures(merged["all"]["wz"])["corr"] == pytest.approx(np.corrcoef(p, e)[0, 1])


def test_mismatched_inputs_are_refused_and_the_csv_holds_every_tick(tmp_path):
    with pytest.raises(ValueError, match="disagree"):
        shadow.tick_stats(["walk"], np.zeros((2, 12)), np.zeros((2, 12)))
    with pytest.raises(ValueError):
        shadow.tick_stats(["walk"], np.zeros((1, 11)), np.zeros((1, 11)))
    p, e = _cmds([(0.3, 0, 0.6), (0, 0, 0)]), _cmds([(0.2, 0, -0.6), (0, 0, 0)])
    shadow.write_csv(tmp_path / "s" / "ep.csv", [0.0, 0.2], ["search", "walk"], p, e)
    rows = list(csv.DictReader(open(tmp_path / "s" / "ep.csv")))
    assert [r["phase"] for r in rows] == ["search", "walk"]
    assert float(rows[0]["policy_wz"]) == 0.6 and float(rows[0]["expert_wz"]) == -0.6
    t, phases, p2, e2 = shadow.read_csv(tmp_path / "s" / "ep.csv")
    assert t == [0.0, 0.2] and phases == ["search", "walk"]
    np.testing.assert_allclose(p2, p)
    np.testing.assert_allclose(e2, e)


def test_onset_sums_split_a_phase_by_time_since_it_began():
    # two intercept runs: the first starts on the wrong side and turns right a window later
    phases = ["search", "intercept", "intercept", "intercept", "intercept", "walk", "intercept", "intercept"]
    e = _cmds([(0, v, 0) for v in (0, -0.3, -0.3, -0.3, 0, 0, 0.3, 0.3)])
    p = _cmds([(0, v, 0) for v in (0, 0.3, 0, -0.3, -0.3, 0, 0.3, 0)])
    s = shadow.onset_sums(phases, p, e, "intercept", "vy", window_ticks=2, windows=2)
    assert s["first"] == [(1, -1), (1, 1)]
    # window 0: ticks 1, 2 (first run) and 6, 7 (second); window 1 only tick 3 (tick 4 the expert stands)
    assert s["moving"] == [4, 1] and s["policy_moves"] == [2, 1] and s["same_way"] == [1, 1]
    # one window takes every tick; a phase that never comes gives nothing
    assert shadow.onset_sums(phases, p, e, "intercept", "vy", 2, 1)["moving"] == [5]
    assert shadow.onset_sums(phases, p, e, "brace", "vy", 2, 3) == {
        "moving": [0, 0, 0], "policy_moves": [0, 0, 0], "same_way": [0, 0, 0], "first": []}


def test_report_lists_each_family_field_and_phase():
    st = shadow.tick_stats(["walk", "walk", "search"], _cmds([(0.3, 0, 0), (0.3, 0, 0), (0, 0, 0.6)]),
                           _cmds([(0.3, 0, 0), (0, 0, 0.6), (0, 0, 0.6)]))
    text = "\n".join(shadow.report_lines({"go_to": st}))
    # the expert walks on 1 of 3 ticks (the policy too: same way 1/1), stands on 2 (the policy on 1)
    assert "| go_to | vx | 3 | 33% | 100% | 50% | 67% |" in text
    assert "| go_to | walk | 67% |" in text and "| go_to | search | 33% |" in text
    assert "succeeded" not in text
    text = "\n".join(shadow.report_lines({"go_to": st}, {"go_to": {"failed": st}}))
    assert "| go_to | failed | 3 | 100% / 67% | – / 100% | 50% / 67% |" in text   # wz: only the search tick goes its way


def test_by_family_merges_per_family_and_outcome_and_skips_unwatched_episodes():
    one = shadow.tick_stats(["walk"], _cmds([(0.3, 0, 0)]), _cmds([(0.3, 0, 0)]))
    two = shadow.tick_stats(["walk", "search"], _cmds([(0, 0, 0), (0, 0, 0.6)]), _cmds([(0.3, 0, 0), (0, 0, 0.6)]))
    results = [{"family": "stop", "success": True, "shadow": one}, {"family": "go_to", "success": False, "shadow": two},
               {"family": "go_to", "success": True, "shadow": one}, {"family": "go_to", "success": False},
               {"family": "distinguish", "success": True}]
    per_family, by_outcome = shadow.by_family(results, ["go_to", "stop", "distinguish"])
    assert list(per_family) == ["go_to", "stop"]                   # order kept, no stats -> no row
    assert per_family["go_to"]["all"]["vx"]["n"] == 3 and per_family["stop"]["all"]["vx"]["n"] == 1
    assert set(by_outcome["go_to"]) == {"succeeded", "failed"} and set(by_outcome["stop"]) == {"succeeded"}
    assert by_outcome["go_to"]["failed"]["all"]["vx"]["same_way"] == 0
    figs = shadow.agreement(per_family["go_to"])
    assert set(figs) == {"all", "walk", "search"} and set(figs["all"]) == {"vx", "vy", "wz"}
    assert figs["all"]["vx"]["same_way"] == pytest.approx(0.5)   # of the two ticks the expert walks
