"""`germ eval --ros` runs the same episodes as the in-process evaluation, gait words and split included."""
import json
import subprocess
import sys

from quard_sim.tasks.scenes import episode_scene


def test_ros_evaluation_runs_the_planned_episodes_with_their_gait_words_and_split(tmp_path):
    out = tmp_path / "eval"
    gaits = ["bounding", "pacing"]
    proc = subprocess.run([sys.executable, "-m", "germ_policy.evaluate", "--driver", "expert", "--ros",
                           "--families", "go_to", "--episodes", "2", "--seed", "7", "--gaits", *gaits,
                           "--split", "unseen", "--videos", "0", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())["results"]
    assert [(r["family"], r["seed"], r["gait"]) for r in results] == [("go_to", 7, "bounding"), ("go_to", 8, "pacing")]
    for r in results:
        # Each episode is the in-process evaluation's scene: same instruction (held-out objects and
        # phrasings), the gait word asked for.
        assert r["instruction"] == episode_scene("go_to", r["seed"], split="held_out", gait=r["gait"]).instruction
        assert r["instruction"] != episode_scene("go_to", r["seed"], gait=r["gait"]).instruction
        assert r["gait"] in r["instruction"]
        assert r["status"] in ("success", "failure", "timeout")
    assert sum(r["success"] for r in results) >= 1, results   # the expert, through the graph
