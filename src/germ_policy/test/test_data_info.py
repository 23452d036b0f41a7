"""`germ data info`: table, chart and the numbers behind them."""
from __future__ import annotations

import json

from germ_policy.data import episode_bag as eb
from germ_policy.data.dataset import index_bags
from germ_policy.data.info import main, summarize

from episode_fixtures import write_episode


def make_dataset(root):
    write_episode(root, "d0", source="demo", family="go_to", seed=0)
    write_episode(root, "d1", source="demo", family="go_to", seed=1, seconds=3.0)
    write_episode(root, "a0", source="auto", family="stop", final=eb.FAILURE, seed=2)
    write_episode(root, "a1", source="auto", family="stop", final=eb.TIMEOUT, seed=3)
    write_episode(root, "g0", source="auto", family="go_through", final=eb.TIMEOUT, seed=4, expert=True)  # DAgger
    (root / eb.PARTIAL_DIR / "killed").mkdir(parents=True)


def test_summary_counts(tmp_path):
    make_dataset(tmp_path)
    s = summarize(index_bags(tmp_path, progress=False))
    go_to, stop = s["families"]["go_to"], s["families"]["stop"]
    assert go_to["episodes"] == 2 and go_to["success"] == 2 and go_to["demo"] == 2
    assert go_to["frames"] == 20 + 30 and go_to["steps"] == 10 + 15 and go_to["demo_steps"] == 25
    assert stop["failure"] == 1 and stop["timeout"] == 1 and stop["auto"] == 2 and "demo" not in stop
    dagger = s["families"]["go_through"]
    assert dagger["labelled"] == 1 and dagger["auto"] == 1 and dagger["demo_steps"] == 10  # trained on as demos
    assert go_to["labelled"] == 0 and stop["labelled"] == 0
    assert s["total"]["episodes"] == 5 and s["total"]["bytes"] > 0
    assert [name for name, _ in s["skipped"]] == ["killed"]
    assert s["not_successful"] == [("synthetic", 3)]  # the failure and the two timeouts


def test_main_prints_table_and_writes_chart(tmp_path, capsys):
    make_dataset(tmp_path / "ds")
    png = tmp_path / "chart.png"
    assert main(["info", str(tmp_path / "ds"), "--png", str(png), "--json"]) == 0
    out = capsys.readouterr().out
    assert "go_to" in out and "stop" in out and "killed" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["total"]["episodes"] == 5 and summary["total"]["labelled"] == 1


def test_missing_folder_is_a_clear_error(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing"), "--no-chart"]) == 2
    assert "no such bag folder" in capsys.readouterr().err
