import json

import numpy as np
import pytest

from germ_policy import evaluate as ev


def _random_checkpoint(tmp_path):
    """A small untrained germ that never ends an episode itself, saved under tmp_path/ckpt."""
    import torch

    from _germ_testing import never_terminates, small_config
    from germ_policy.policies.germ.modeling_germ import GermModel, save_pretrained

    torch.manual_seed(0)
    return save_pretrained(never_terminates(GermModel(small_config("germ", pretrained_backbone=False))),
                           tmp_path / "ckpt")


def test_episodes_file_errors_name_the_line(tmp_path):
    f = tmp_path / "eps.jsonl"
    f.write_text('{"family": "go_to", "seed": 1}\n{"famly": "stop"}\n')
    with pytest.raises(ValueError, match=r"eps.jsonl:2: unknown keys"):
        ev.load_episodes_file(f)
    f.write_text("# nothing\n\n")
    with pytest.raises(ValueError, match="no episodes"):
        ev.load_episodes_file(f)
    f.write_text('{"seed": 3}\n')
    with pytest.raises(ValueError, match="family or an instruction"):
        ev.load_episodes_file(f)


def test_the_episodes_as_run_are_written_as_a_file_that_runs_them_again(tmp_path):
    cfg = ev.EvalConfig(families=("go_to", "stop"), episodes=3, gaits=("trotting", "bounding"), seed=40)
    jobs = ev.plan(cfg)
    ev.write_episodes_file(jobs, tmp_path / "episodes.jsonl")
    assert ev.load_episodes_file(tmp_path / "episodes.jsonl") == jobs
    assert '"instruction"' not in (tmp_path / "episodes.jsonl").read_text()   # the seed draws the scene
    f = tmp_path / "mine.jsonl"
    f.write_text(json.dumps({"family": "go_to", "seed": 7, "target": "red cube", "scene": {"goto_dist": [2.0, 2.5]}}) + "\n")
    ev.write_episodes_file(ev.plan(ev.EvalConfig(episodes_file=str(f))), tmp_path / "again.jsonl")
    assert ev.load_episodes_file(tmp_path / "again.jsonl") == ev.load_episodes_file(f)


def test_plan_covers_families_times_episodes_with_distinct_seeds():
    jobs = ev.plan(ev.EvalConfig(families=("go_to", "stop"), episodes=3, split="unseen"))
    assert [(j.family, j.seed) for j in jobs][:4] == [("go_to", 1_000_000), ("go_to", 1_000_001),
                                                     ("go_to", 1_000_002), ("stop", 1_000_000)]
    assert len(jobs) == 6 and all(j.split == "held_out" for j in jobs)


def test_evaluation_runs_exactly_the_episodes_of_the_file(tmp_path):
    f = tmp_path / "mine.jsonl"
    lines = [
        {"instruction": "Turn towards the box with letter B quickly with a trotting gait.", "seed": 4},
        {"instruction": "Go to the purple unicorn.", "seed": 1},       # cannot be grounded
        {"family": "go_to", "seed": 7, "target": "red cube", "timeout": 1.0},
    ]
    f.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    cfg = ev.EvalConfig(driver="expert", episodes_file=str(f), workers=1, videos=1, out=tmp_path / "out")
    summary = ev.evaluate(cfg, progress=False)
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    got = [(r["seed"], r["status"]) for r in data["results"]]
    assert [s for s, _ in got] == [4, 1, 7] and summary["episodes"] == 3
    assert got[1] == (1, "invalid") and "unicorn" in data["results"][1]["detail"]
    assert got[2] == (7, "timeout")
    assert data["results"][0]["family"] == "distinguish" and data["results"][0]["status"] != "invalid"
    assert summary["invalid_episodes"] == 1 and set(summary["per_family"]) == {"distinguish", "go_to"}
    assert (tmp_path / "out" / "success.png").stat().st_size > 1000
    md = (tmp_path / "out" / "results.md").read_text()
    assert "| distinguish |" in md
    # the failure analysis: the expert faced its box, so the box was in view; the 1 s go_to timed out
    trace = data["results"][0]["trace"]
    assert data["results"][0]["success"] and trace["in_view_frac"] > 0 and trace["first_seen_s"] is not None
    assert 0 < trace["visible_frac"] <= trace["in_view_frac"] + 0.05    # what the camera shows of the box
    assert "trace" not in data["results"][1]
    assert "## How episodes ended" in md and "| go_to | 0 | 1 |" in md
    assert len(list((tmp_path / "out" / "videos").glob("*.mp4"))) == 1
    assert ev.load_episodes_file(tmp_path / "out" / "episodes.jsonl") == ev.load_episodes_file(f)


def test_wilson_interval_matches_the_textbook_values_and_stays_inside_0_1():
    # 0 of 20: the upper end is z^2 / (n + z^2) = 0.1611; 10 of 20: 0.2993-0.7007
    assert ev.wilson_interval(0, 20) == pytest.approx((0.0, 0.1611), abs=1e-4)
    assert ev.wilson_interval(10, 20) == pytest.approx((0.2993, 0.7007), abs=1e-4)
    assert ev.wilson_interval(20, 20) == pytest.approx((0.8389, 1.0), abs=1e-4)
    lo40, hi40 = ev.wilson_interval(29, 40)
    lo400, hi400 = ev.wilson_interval(290, 400)
    assert lo40 < lo400 < 0.725 < hi400 < hi40          # ten times the episodes, a narrower interval
    for bad in ((3, 2), (-1, 5), (0, 0)):
        with pytest.raises(ValueError):
            ev.wilson_interval(*bad)


def test_reports_give_each_rate_its_interval_and_the_mean_one_only_for_even_families(tmp_path):
    def res(family, ok):
        return {"family": family, "seed": 0, "instruction": "x", "status": "success" if ok else "timeout",
                "success": ok}
    even = [res("go_to", i < 10) for i in range(20)] + [res("stop", False) for _ in range(20)]
    s = ev.summarise(even)
    assert s["per_family"]["go_to"]["ci95"] == pytest.approx([0.2993, 0.7007], abs=1e-4)
    assert s["per_family"]["stop"]["ci95"] == pytest.approx([0.0, 0.1611], abs=1e-4)
    assert s["mean_success_rate"] == 0.25 and s["mean_ci95"] == pytest.approx(list(ev.wilson_interval(10, 40)), abs=1e-4)
    uneven = ev.summarise(even[:30])                     # 20 go_to, 10 stop: pooled is not the mean
    assert uneven["mean_ci95"] is None and uneven["mean_success_rate"] == 0.25
    ev.write_reports(tmp_path, ev.EvalConfig(driver="expert", out=tmp_path), even, 1.0)
    md = (tmp_path / "results.md").read_text()
    assert "| go_to | 20 | 10 | 50% | 30–70% |" in md and "| stop | 20 | 0 | 0% | 0–16% |" in md
    assert json.loads((tmp_path / "results.json").read_text())["per_family"]["stop"]["ci95"][1] == 0.1611


def test_failure_table_tells_spinning_and_walking_off_apart():
    def ep(status, spin, min_d, final_d, family="go_through"):
        return {"family": family, "status": status, "success": status == "success",
                "trace": {"spin_frac": spin, "in_view_frac": 0.2, "min_dist_m": min_d, "final_dist_m": final_d}}
    eps = [ep("timeout", 0.9, 0.5, 0.7), ep("timeout", 0.1, 1.0, 9.0), ep("timeout", 0.1, 1.0, 2.5),
           ep("success", 0.3, -0.4, 0.3), ep("failure", 0.2, 0.1, 0.1)]
    rows = ev.failure_table(eps)
    assert "| go_through | 1 | 3 | 1 | 1 | 1 | 20% | - | 0.50 |" in rows      # no visible_frac: older results
    for r, vis in zip(eps, (0.1, 0.0, 0.2, 0.9, 0.3)):
        r["trace"]["visible_frac"] = vis
    assert "| go_through | 1 | 3 | 1 | 1 | 1 | 20% | 30% | 0.50 |" in ev.failure_table(eps)
    assert not any("Obstacle" in r for r in rows)
    avoid = [ep("success", 0.2, 0.3, 0.3, "go_avoid"), ep("failure", 0.2, 2.0, 2.0, "go_avoid"),
             ep("failure", 0.2, 1.5, 1.5, "go_avoid")]
    for r, gap in zip(avoid, (0.8, 0.1, 0.2)):
        r["trace"]["obstacle_m"] = gap
    note = [r for r in ev.failure_table(avoid) if r.startswith("Obstacle")]
    assert len(note) == 1 and "successes 0.80 m (1), failures 0.20 m (2)" in note[0]


@pytest.mark.parametrize("decide_hz", [5.0, 10.0])
def test_policy_driver_sees_one_frame_per_tick_and_runs_to_the_end(tmp_path, monkeypatch, decide_hz):
    from germ_policy.policies.germ.modeling_germ import GermPolicy

    ckpt = _random_checkpoint(tmp_path)
    seen = []
    original = GermPolicy.act

    def spy(self, images, instruction):
        seen.append(images.copy())
        return original(self, images, instruction)

    monkeypatch.setattr(GermPolicy, "act", spy)
    from quard_sim.world import World
    renders, render = [], World.render

    def count(self, camera="head", *a, **k):
        renders.append(camera)
        return render(self, camera, *a, **k)

    monkeypatch.setattr(World, "render", count)
    ev._DRIVER.clear()
    f = tmp_path / "one.jsonl"
    f.write_text(json.dumps({"family": "go_to", "seed": 3, "timeout": 1.0}) + "\n")
    cfg = ev.EvalConfig(driver="policy", checkpoint=str(ckpt), episodes_file=str(f), workers=1, videos=0,
                        out=tmp_path / "out", smooth_bins=2, decide_hz=decide_hz)
    summary = ev.evaluate(cfg, progress=False)
    assert summary["episodes"] == 1
    assert ev._DRIVER["policy"].smooth_bins == 2   # --smooth-bins reaches the decoder
    result = json.loads((tmp_path / "out" / "results.json").read_text())["results"][0]
    assert result["status"] in ("timeout", "failure")
    # 5 Hz over ~1 s: about 5 decisions; each new decision shifts the history by exactly one frame.
    # At 10 Hz twice as many, and the history (frames 0.2 s apart) shifts by one every second decision.
    k = int(decide_hz / 5)
    assert 4 * k <= len(seen) <= 7 * k
    for prev, cur in zip(seen, seen[k:]):
        assert (cur[:-1] == prev[1:]).all()
    if k > 1:
        assert not all((a[:-1] == b[1:]).all() for a, b in zip(seen, seen[1:]))
    # without a video only the decisions' frames are rendered (the loop's camera frames would be unused)
    assert renders.count("head") == len(seen)


def test_sampled_decoding_is_seeded_by_the_episode_and_recorded(tmp_path, monkeypatch):
    from germ_policy.policies.germ.modeling_germ import GermPolicy

    ckpt = _random_checkpoint(tmp_path)
    decided, original = [], GermPolicy.act

    def spy(self, *a, **k):
        bins, vec = original(self, *a, **k)
        decided.append(bins.copy())
        return bins, vec

    monkeypatch.setattr(GermPolicy, "act", spy)
    f = tmp_path / "one.jsonl"
    f.write_text(json.dumps({"family": "go_to", "seed": 3, "timeout": 1.0}) + "\n")
    runs = []
    for name, temperature in (("a", 1.0), ("b", 1.0), ("greedy", 0.0)):
        ev._DRIVER.clear()
        decided.clear()
        ev.evaluate(ev.EvalConfig(driver="policy", checkpoint=str(ckpt), episodes_file=str(f), workers=1, videos=0,
                                  out=tmp_path / name, sample_temperature=temperature), progress=False)
        runs.append(np.array(decided))
    np.testing.assert_array_equal(runs[0], runs[1])        # the same episode, the same draws
    assert runs[0].shape == runs[2].shape and (runs[0] != runs[2]).any()
    meta = json.loads((tmp_path / "a" / "results.json").read_text())
    assert meta["sample_temperature"] == 1.0 and meta["sample_fields"] == ["vx", "vy", "wz"]
    assert "sample_temperature" not in json.loads((tmp_path / "greedy" / "results.json").read_text())
    assert "sampled at T = 1" in (tmp_path / "a" / "results.md").read_text()


def test_plan_cycles_the_given_gait_words():
    jobs = ev.plan(ev.EvalConfig(families=("stop",), episodes=4, gaits=("trotting", "bounding")))
    assert [j.gait for j in jobs] == ["trotting", "bounding", "trotting", "bounding"]


def test_latency_option_is_bounded_and_in_process_only():
    from germ_policy.evaluate import parse_args
    assert parse_args(["--driver", "expert", "--latency-ms", "100"]).latency_ms == 100.0
    assert parse_args(["--driver", "expert", "--smooth-bins", "3"]).smooth_bins == 3
    assert parse_args(["--driver", "expert", "--beam-width", "4"]).beam_width == 4
    assert parse_args(["--checkpoint", "c", "--decide-hz", "10"]).decide_hz == 10.0
    sampled = parse_args(["--checkpoint", "c", "--sample-temperature", "0.5", "--sample-fields", "wz", "wz"])
    assert (sampled.sample_temperature, sampled.sample_fields) == (0.5, ("wz",))
    for bad in (["--sample-temperature", "-1"], ["--sample-temperature", "nan"], ["--sample-temperature", "1", "--ros"],
                ["--sample-temperature", "1", "--beam-width", "2"], ["--sample-temperature", "1", "--ensemble", "d"],
                ["--sample-fields", "speed"]):
        with pytest.raises(SystemExit):
            parse_args(["--checkpoint", "c", *bad])
    for bad in (["--decide-hz", "7"], ["--decide-hz", "0"], ["--decide-hz", "10", "--ros"],
                ["--decide-hz", "10", "--latency-ms", "20"]):
        with pytest.raises(SystemExit):
            parse_args(["--checkpoint", "c", *bad])
    with pytest.raises(SystemExit):
        parse_args(["--driver", "expert", "--decide-hz", "10"])
    assert parse_args(["--checkpoint", "c", "--ensemble", "d", "e"]).ensemble == ("d", "e")
    for bad in (["--ensemble", "d", "--ros"], ["--ensemble", "d", "--beam-width", "2"],
                ["--ensemble", "d", "--smooth-bins", "1"]):
        with pytest.raises(SystemExit):
            parse_args(["--checkpoint", "c", *bad])
    for bad in (["--latency-ms", "200"], ["--latency-ms", "-1"], ["--latency-ms", "50", "--ros"],
                ["--smooth-bins", "-1"], ["--smooth-bins", "2", "--ros"], ["--beam-width", "0"],
                ["--beam-width", "4", "--ros"], ["--beam-width", "4", "--smooth-bins", "1"]):
        with pytest.raises(SystemExit):
            parse_args(["--driver", "expert", *bad])


def test_scenes_from_bags_rerun_the_recorded_scenes_first_n_per_family(tmp_path, capsys):
    from episode_fixtures import write_episode
    from quard_sim.tasks.scenes import episode_scene

    def record(name, family, seed, gait, instruction=None):
        scene = episode_scene(family, seed, gait=gait)
        return write_episode(tmp_path / "bags", name, family=family, seed=seed,
                             instruction=instruction or scene.instruction, seconds=0.4)

    record("a", "stop", 12, "bounding")
    record("b", "stop", 3, "trotting")
    record("c", "stop", 7, "pacing")
    record("d", "go_to", 5, "bounding")
    broken = record("e", "go_to", 1, "trotting")
    (mcap,) = broken.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[:-100])          # truncated: skipped, said so
    eps = ev.scenes_from_bags([tmp_path / "bags"], families=("go_to", "stop"), per_family=2)
    assert [(e.family, e.seed, e.gait) for e in eps] == [("go_to", 5, "bounding"), ("stop", 3, "trotting"),
                                                         ("stop", 7, "pacing")]
    assert "skipping" in capsys.readouterr().err
    # the plan of `germ eval --scenes-from` is the same, and the gaits option is refused beside it
    cfg = ev.parse_args(["--driver", "expert", "--scenes-from", str(tmp_path / "bags"), "--episodes", "1"])
    assert [(e.family, e.seed) for e in ev.plan(cfg)][:2] == [("go_to", 5), ("stop", 3)]
    with pytest.raises(SystemExit):
        ev.parse_args(["--driver", "expert", "--scenes-from", "x", "--gaits", "trotting"])
    # a bag whose seed does not give its instruction was recorded with other scene settings
    record("f", "go_to", 2, "trotting", instruction=episode_scene("go_to", 9).instruction)
    with pytest.raises(ValueError, match="f: seed 2 gives the scene"):
        ev.scenes_from_bags([tmp_path / "bags"], families=("go_to",), per_family=5)


def test_an_ensemble_of_one_checkpoint_twice_drives_as_that_checkpoint(tmp_path):
    """--ensemble reaches the episode: the same checkpoint twice averages equal values, so every
    decision, and the episode's end, is the checkpoint's own."""
    import torch

    from _germ_testing import never_terminates, small_config, trained_looking
    from germ_policy.policies.germ.ensemble import EnsemblePolicy
    from germ_policy.policies.germ.modeling_germ import GermModel, save_pretrained

    torch.manual_seed(0)
    ckpt = save_pretrained(never_terminates(trained_looking(GermModel(small_config("germ", pretrained_backbone=False)))),
                           tmp_path / "ckpt")
    f = tmp_path / "one.jsonl"
    f.write_text(json.dumps({"family": "go_to", "seed": 5, "timeout": 2.0}) + "\n")
    runs = {}
    for name, ensemble in (("alone", ()), ("twice", (str(ckpt),))):
        ev._DRIVER.clear()
        cfg = ev.EvalConfig(driver="policy", checkpoint=str(ckpt), episodes_file=str(f), workers=1, videos=0,
                            out=tmp_path / name, ensemble=ensemble)
        ev.evaluate(cfg, progress=False)
        assert isinstance(ev._DRIVER["policy"], EnsemblePolicy) == bool(ensemble)
        runs[name] = json.loads((tmp_path / name / "results.json").read_text())
    assert runs["twice"]["ensemble"] == [str(ckpt)]
    a, b = runs["alone"]["results"][0], runs["twice"]["results"][0]
    assert (a["status"], a["elapsed"], a["trace"]) == (b["status"], b["elapsed"], b["trace"])


def test_an_ego_motion_policy_gets_the_simulators_pose_at_each_history_frame(tmp_path, monkeypatch):
    import torch

    from _germ_testing import never_terminates, small_config
    from germ_policy.policies.germ.modeling_germ import GermModel, GermPolicy, save_pretrained

    torch.manual_seed(0)
    ckpt = save_pretrained(never_terminates(GermModel(small_config("germ", pretrained_backbone=False,
                                                                   ego_motion=True))), tmp_path / "ckpt")
    seen = []
    original = GermPolicy.act

    def spy(self, images, instruction, poses=None):
        seen.append(np.array(poses))
        return original(self, images, instruction, poses=poses)

    monkeypatch.setattr(GermPolicy, "act", spy)
    ev._DRIVER.clear()
    f = tmp_path / "one.jsonl"
    f.write_text(json.dumps({"family": "go_to", "seed": 3, "timeout": 1.0}) + "\n")
    summary = ev.evaluate(ev.EvalConfig(driver="policy", checkpoint=str(ckpt), episodes_file=str(f), workers=1,
                                        videos=0, out=tmp_path / "out"), progress=False)
    assert summary["episodes"] == 1 and len(seen) >= 4
    assert all(p.shape == (6, 3) and np.isfinite(p).all() for p in seen)
    assert np.allclose(seen[0], seen[0][-1])                     # the first pose stands in for the history
    for prev, cur in zip(seen, seen[1:]):
        assert np.array_equal(cur[:-1], prev[1:])                # one pose per frame, shifting with it
    assert np.abs(seen[-1][-1, :2] - seen[0][-1, :2]).max() > 1e-4   # the robot moved: odometry follows


def test_expert_dims_force_the_experts_bins_of_those_fields_into_each_decision(tmp_path, monkeypatch):
    from germ_policy import action_tokenizer
    from germ_policy.policies.germ.modeling_germ import GermPolicy
    from low_level_ctrl import command_space as cs
    from quard_sim.tasks.expert import Expert

    ckpt = _random_checkpoint(tmp_path)
    expert_cmds, decisions = [], []
    expert_act, policy_act = Expert.act, GermPolicy.act
    monkeypatch.setattr(Expert, "act", lambda self, state: expert_cmds.append(expert_act(self, state)) or expert_cmds[-1])

    def spy(self, images, instruction, poses=None, forced=None):
        out = policy_act(self, images, instruction, forced=forced)
        decisions.append((forced, out[0]))
        return out

    monkeypatch.setattr(GermPolicy, "act", spy)
    ev._DRIVER.clear()
    f = tmp_path / "one.jsonl"
    f.write_text(json.dumps({"family": "stop", "seed": 4, "timeout": 1.5}) + "\n")
    cfg = ev.parse_args(["--checkpoint", str(ckpt), "--episodes-file", str(f), "--workers", "1", "--videos", "0",
                         "--out", str(tmp_path / "out"), "--expert-dims", "vy", "wz", "vy"])
    assert cfg.expert_dims == ("vy", "wz")
    ev.evaluate(cfg, progress=False)
    assert len(decisions) >= 5 and len(expert_cmds) == len(decisions)   # the expert runs at every decision
    vy, wz = cs.INDEX["vy"], cs.INDEX["wz"]
    for cmd, (forced, bins) in zip(expert_cmds, decisions):
        want = action_tokenizer.encode(cmd)
        assert forced == {vy: want[vy], wz: want[wz]}
        assert (bins[vy], bins[wz]) == (want[vy], want[wz])
    assert any(b[wz] != action_tokenizer.encode(cs.stand())[wz] for _, b in decisions)   # the search turn
    report = json.loads((tmp_path / "out" / "results.json").read_text())
    assert report["expert_dims"] == ["vy", "wz"]
    assert "the expert deciding vy wz" in (tmp_path / "out" / "results.md").read_text()
    for bad in (["--expert-dims", "speed"], ["--expert-dims", "vy", "--ros"], ["--expert-dims", "vy", "--beam-width", "2"],
                ["--expert-dims", "vy", "--ensemble", "d"]):
        with pytest.raises(SystemExit):
            ev.parse_args(["--checkpoint", "c", *bad])
    with pytest.raises(SystemExit):
        ev.parse_args(["--driver", "expert", "--expert-dims", "vy"])
    with pytest.raises(SystemExit):
        ev.parse_args(["--checkpoint", "c", "--expert-replace"])          # replace what?
    assert ev.parse_args(["--checkpoint", "c", "--expert-dims", "vx", "--expert-replace"]).expert_replace


def test_expert_phases_and_onset_lend_the_fields_only_at_the_start_of_those_phases(tmp_path, monkeypatch):
    from germ_policy import action_tokenizer
    from germ_policy.policies.germ.modeling_germ import GermPolicy
    from low_level_ctrl import command_space as cs
    from quard_sim.tasks.expert import Expert

    ckpt = _random_checkpoint(tmp_path)
    seen, lent = [], []
    expert_act, policy_act = Expert.act, GermPolicy.act

    def expert_spy(self, state):
        cmd = expert_act(self, state)
        seen.append((self.phase, state.t))
        return cmd

    def policy_spy(self, images, instruction, poses=None, forced=None):
        lent.append(forced)
        return policy_act(self, images, instruction, forced=forced)

    monkeypatch.setattr(Expert, "act", expert_spy)
    monkeypatch.setattr(GermPolicy, "act", policy_spy)
    ev._DRIVER.clear()
    f = tmp_path / "one.jsonl"
    f.write_text(json.dumps({"family": "stop", "seed": 4, "timeout": 3.0}) + "\n")
    cfg_args = ["--checkpoint", str(ckpt), "--episodes-file", str(f), "--workers", "1", "--videos", "0",
                "--expert-dims", "wz", "--expert-phases", "search", "--expert-onset", "0.5"]
    ev.evaluate(ev.parse_args([*cfg_args, "--out", str(tmp_path / "out")]), progress=False)
    # lent on a search tick less than 0.5 s after the search began: at 5 Hz its first three ticks
    began, want = None, []
    for phase, t in seen:
        if began is None or phase != began[0]:
            began = (phase, t)
        want.append(phase == "search" and t - began[1] < 0.5 - 1e-6)
    assert [bool(f) for f in lent] == want and 1 <= sum(want) < len(want)
    report = json.loads((tmp_path / "out" / "results.json").read_text())
    assert (report["expert_phases"], report["expert_onset"]) == (["search"], 0.5)
    assert "in its phases search, the first 0.5 s of each" in (tmp_path / "out" / "results.md").read_text()
    # unset, they stay out of the record (results written before them compare equal)
    plain = ev.report_meta(ev.parse_args(["--checkpoint", "c", "--expert-dims", "wz"]))
    assert "expert_phases" not in plain and "expert_onset" not in plain and "lend_stand" not in plain
    # --lend-stand: the same ticks get the stand command's bin instead of the expert's search turn
    lent.clear()
    ev._DRIVER.clear()
    ev.evaluate(ev.parse_args([*cfg_args, "--out", str(tmp_path / "stand"), "--lend-stand"]), progress=False)
    wz, still = cs.INDEX["wz"], action_tokenizer.encode(cs.stand())[cs.INDEX["wz"]]
    assert [f for f in lent if f] == [{wz: still}] * sum(want)
    assert json.loads((tmp_path / "stand" / "results.json").read_text())["lend_stand"] is True
    for bad in (["--expert-onset", "1"], ["--expert-phases", "search"], ["--lend-stand"],
                ["--expert-dims", "wz", "--expert-phases", "run"],
                ["--expert-dims", "wz", "--expert-onset", "-1"], ["--expert-dims", "wz", "--expert-onset", "nan"]):
        with pytest.raises(SystemExit):
            ev.parse_args(["--checkpoint", "c", *bad])


def test_shadow_records_the_expert_beside_the_policy_without_changing_the_episode(tmp_path, monkeypatch):
    import csv

    from low_level_ctrl import command_space as cs
    from quard_sim.tasks.expert import Expert

    ckpt = _random_checkpoint(tmp_path)
    f = tmp_path / "one.jsonl"
    f.write_text(json.dumps({"family": "stop", "seed": 4, "timeout": 1.5}) + "\n")
    base = ["--checkpoint", str(ckpt), "--episodes-file", str(f), "--workers", "1", "--videos", "0"]

    def run(name, *extra):
        ev._DRIVER.clear()
        ev.evaluate(ev.parse_args([*base, "--out", str(tmp_path / name), *extra]), progress=False)
        return json.loads((tmp_path / name / "results.json").read_text())

    plain = run("plain")
    expert_cmds, expert_act = [], Expert.act
    monkeypatch.setattr(Expert, "act", lambda self, s: expert_cmds.append(expert_act(self, s)) or expert_cmds[-1])
    shadowed = run("shadow", "--shadow")
    a, b = plain["results"][0], shadowed["results"][0]
    assert (a["status"], a["elapsed"], a["trace"]) == (b["status"], b["elapsed"], b["trace"])   # watched, not driven
    rows = list(csv.DictReader(open(tmp_path / "shadow" / "shadow" / "000_stop_4.csv")))
    assert len(rows) == len(expert_cmds) >= 5
    for row, cmd in zip(rows, expert_cmds):
        assert [float(row[f"expert_{k}"]) for k in cs.FIELDS] == pytest.approx(cmd, abs=1e-3)
    assert {r["phase"] for r in rows} <= {"search", "intercept", "brace", "look", "touch", "hold"}
    figs = shadowed["shadow_agreement"]["stop"]["all"]
    assert figs["wz"]["ticks"] == len(rows) and shadowed["shadow"] is True and plain["shadow"] is False
    assert "The policy beside the expert" in (tmp_path / "shadow" / "results.md").read_text()
    assert "shadow" not in plain["results"][0] and "shadow_agreement" not in plain
    # the expert's own velocities forced into the decode: the policy's command is the expert's, to a bin
    forced = run("forced", "--shadow", "--expert-dims", "vx", "vy", "wz")["shadow_agreement"]["stop"]["all"]
    assert all(forced[k]["within"] == 1.0 for k in ("vx", "vy", "wz"))
    assert figs["wz"]["within"] < 1.0                             # a random policy does not search as the expert
    for bad in (["--shadow", "--ros"], ["--driver", "expert", "--shadow"]):
        with pytest.raises(SystemExit):
            ev.parse_args(["--checkpoint", "c", *bad])
