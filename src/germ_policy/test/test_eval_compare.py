import json

import pytest

from germ_policy import eval_compare as cmp
from germ_policy import evaluate as ev


def write_eval(out, outcomes, checkpoint, invalid_seed=None):
    """A real `germ eval` report folder (write_reports) with the given (family, seed) -> success."""
    results = [{"family": f, "seed": s, "instruction": f"{f} {s}", "split": "seen", "gait": "",
                "status": "success" if ok else "timeout", "success": ok, "detail": "", "elapsed": 1.0}
               for (f, s), ok in outcomes.items()]
    if invalid_seed is not None:
        results.append({"family": "", "seed": invalid_seed, "instruction": "Go to the unicorn.", "split": "seen",
                        "gait": "", "status": "invalid", "success": False, "detail": "unknown", "elapsed": 0.0})
    ev.write_reports(out, ev.EvalConfig(checkpoint=checkpoint, out=out), results, 1.0)
    return out


def test_discordant_episodes_give_mcnemar_z_and_the_exact_sign_test(tmp_path, capsys):
    # go_to: A and B share 5 successes, only A 2, only B 8 -> z = 6 / sqrt(10), p = 2 * 56 / 1024
    a = {("go_to", s): s < 7 for s in range(20)}
    b = {("go_to", s): s < 5 or 7 <= s < 15 for s in range(20)}
    a.update({("stop", s): s == 0 for s in range(4)})
    b.update({("stop", s): s == 0 for s in range(4)})
    a1 = write_eval(tmp_path / "a1", {k: v for k, v in a.items() if k[0] == "go_to"}, "ckpt_a")
    a2 = write_eval(tmp_path / "a2", {k: v for k, v in a.items() if k[0] == "stop"}, "ckpt_a", invalid_seed=99)
    b_only = {**b, ("stop", 50): True}   # run by B only: left out
    b1 = write_eval(tmp_path / "b", b_only, "ckpt_b")
    assert cmp.main(["--a", str(a1), str(a2), "--b", str(b1), "--out", str(tmp_path / "c.md")]) == 0
    text = capsys.readouterr().out
    assert text == (tmp_path / "c.md").read_text()
    assert "A = ckpt_a" in text and "B = ckpt_b" in text
    assert "| go_to | 20 | 7 (35.0%) | 13 (65.0%) | 2 | 8 | +1.90 | 0.109 |" in text
    assert "| stop | 4 | 1 (25.0%) | 1 (25.0%) | 0 | 0 | +0.00 | 1.000 |" in text
    assert "| **all** | 24 | 8 " in text and "B - A: +6 of 24 paired episodes" in text
    assert "within chance" in text and "1 episode(s) run by one side only, 1 that could not be grounded" in text


def test_a_lopsided_difference_is_called_significant():
    t = cmp.Paired(only_a=1, only_b=12, episodes=40)
    assert t.p_exact == pytest.approx(2 * 14 / 2 ** 13) and t.p_exact < 0.05
    assert t.z == pytest.approx(11 / 13 ** 0.5)


def test_the_paired_difference_gets_an_interval_that_excludes_zero_only_when_lopsided(capsys, tmp_path):
    lopsided, even = cmp.Paired(only_a=1, only_b=12, episodes=40), cmp.Paired(only_a=6, only_b=7, episodes=40)
    lo, hi = lopsided.diff_ci95()
    assert 0 < lo < 11 / 40 < hi                       # p < 0.05 (the test above): the interval leaves 0 out
    lo, hi = even.diff_ci95()
    assert lo < 0 < 1 / 40 < hi
    # no discordant episode: not a point at 0 (the plain Wald interval would be), but symmetric round it
    lo, hi = cmp.Paired(episodes=20, a=10, b=10).diff_ci95()
    assert lo == pytest.approx(-hi) and hi > 0.05
    # by hand: b~ = 8.5, c~ = 2.5, n~ = 22 -> 6/22 +- 1.96 sqrt(11 - 36/22) / 22
    assert cmp.Paired(only_a=2, only_b=8, episodes=20).diff_ci95() == pytest.approx((0.0001, 0.5454), abs=1e-3)
    assert cmp.Paired(only_b=30, episodes=30).diff_ci95()[1] <= 1.0
    a = write_eval(tmp_path / "a", {("go_to", s): s < 7 for s in range(20)}, "x")
    b = write_eval(tmp_path / "b", {("go_to", s): s < 5 or 7 <= s < 15 for s in range(20)}, "y")
    assert cmp.main(["--a", str(a), "--b", str(b)]) == 0
    text = capsys.readouterr().out
    assert "| go_to | 20 | 7 (35.0%) | 13 (65.0%) | 2 | 8 | +1.90 | 0.109 | +0 to +55 |" in text
    assert "(+30.0 points, 95 % interval +0.0 to +54.5)" in text


def test_runs_without_shared_episodes_or_results_are_refused(tmp_path, capsys):
    a = write_eval(tmp_path / "a", {("go_to", 1): True}, "x")
    b = write_eval(tmp_path / "b", {("go_to", 2): True}, "y")
    assert cmp.main(["--a", str(a), "--b", str(b)]) == 2
    assert "share no episode" in capsys.readouterr().err
    assert cmp.main(["--a", str(a), "--b", str(tmp_path / "nothing")]) == 2
    assert "no results.json" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text(json.dumps({"rates": 1}))
    assert cmp.main(["--a", str(a), "--b", str(tmp_path / "bad.json")]) == 2
    assert "not a germ eval results.json" in capsys.readouterr().err
    assert cmp.main(["--a", str(a), str(a), "--b", str(b)]) == 2   # the same episodes twice on one side
    assert "already in an earlier folder" in capsys.readouterr().err
