"""Episode on the MuJoCo World: reset rules, status, contacts, the expert end to end, determinism."""
import numpy as np
import pytest

from low_level_ctrl import command_space as cs
from quard_sim.tasks.episode import Episode, EpisodeConfig
from quard_sim.tasks.expert import Expert
from quard_sim.tasks.instructions import InstructionError, TaskSpec
from quard_sim.tasks.success import Status, SuccessConfig


@pytest.fixture()
def episode():
    ep = Episode()
    yield ep
    ep.close()


def test_reset_by_instruction_family_and_bad_input(episode):
    with pytest.raises(ValueError, match="no task family"):
        episode.reset()
    scene = episode.reset(instruction="Stop the blue ball quickly with a trotting gait.", seed=4)
    assert scene.spec == TaskSpec("stop", "blue ball", "quickly", "trotting")
    assert episode.report.status == Status.RUNNING and episode.report.instruction == scene.instruction
    first_id = episode.report.episode_id
    with pytest.raises(InstructionError):
        episode.reset(instruction="go to the pink dragon", seed=1)
    assert episode.scene is scene                                   # a bad request keeps the episode
    again = episode.reset(seed=5)                                   # empty family keeps "stop"
    assert again.family == "stop" and episode.report.episode_id != first_id
    st = episode.task_state()
    assert np.allclose(st.ball_vel, again.target.velocity, atol=0.05)   # rolling from the start
    assert abs(st.t) < 1e-9 and st.base_xy == pytest.approx(again.robot_start[:2], abs=0.02)


def test_expert_solves_distinguish_and_status_is_sticky(episode):
    # Trotting: the gait the model-based controller walks reliably (bound / pace may fall).
    scene = episode.reset(instruction="Distinguish letter H normally with a trotting gait.", seed=2)
    ticks = []
    report = episode.run(Expert(scene).act, on_tick=ticks.append)
    assert report.status == Status.SUCCESS and report.reward == 1.0, report
    assert ticks[-1].command[cs.INDEX["terminate"]] == 1.0 and 0 < report.elapsed < 20
    assert episode.update(command=cs.STAND).status == Status.SUCCESS


def test_contacts_reach_the_task_state(episode):
    scene = episode.reset("stop", seed=1)
    w = episode.world
    _, qa, va = episode._ball
    bs = w.base_state()
    fwd = np.array([np.cos(bs.yaw), np.sin(bs.yaw)])
    w.data.qpos[qa:qa + 2] = bs.pos[:2] + fwd * 0.3                # ball pushed into the robot's front
    w.data.qvel[va:va + 6] = 0
    assert scene.target.body not in episode.task_state().touching
    for _ in range(20):
        w.step()
        episode.note_contacts()
    assert scene.target.body in episode.task_state().touching
    w.data.qpos[qa:qa + 2] = bs.pos[:2] + fwd * 2.0                # away again: no longer touching
    w.step()
    assert episode.task_state().touching == frozenset()


def test_timeout_and_early_terminate():
    cfg = EpisodeConfig(success=SuccessConfig(timeouts={f: 1.0 for f in
                                                        ("go_to", "go_avoid", "stop", "distinguish", "go_through")}))
    ep = Episode(cfg)
    ep.reset("go_to", seed=0)
    report = ep.run(lambda st: cs.STAND)
    assert report.status == Status.TIMEOUT and report.reward == 0.0 and report.elapsed >= 1.0
    ep.reset("go_to", seed=0)
    done = cs.STAND.copy()
    done[cs.INDEX["terminate"]] = 1.0
    report = ep.run(lambda st: done)
    assert report.status == Status.FAILURE and "terminate" in report.detail
    ep.close()


def test_command_delay_holds_the_previous_command_for_part_of_each_tick():
    """germ eval --latency-ms: each command starts that much after its tick (a stand before the
    first), so a robot told to turn all the time starts turning later and turns less in 1 s."""
    cfg = EpisodeConfig(success=SuccessConfig(timeouts={f: 1.0 for f in
                                                        ("go_to", "go_avoid", "stop", "distinguish", "go_through")}))
    turn = cs.STAND.copy()
    turn[cs.INDEX["wz"]] = 1.0
    turned = {}
    ep = Episode(cfg)
    try:
        for delay in (0.0, 0.15):
            ep.reset("go_to", seed=0)
            yaw0 = ep.world.base_state().rpy[2]
            assert ep.run(lambda st: turn, command_delay=delay).status == Status.TIMEOUT
            turned[delay] = abs(np.angle(np.exp(1j * (ep.world.base_state().rpy[2] - yaw0))))
        with pytest.raises(ValueError, match="command_delay"):
            ep.run(lambda st: turn, command_delay=0.2)       # a whole policy period
    finally:
        ep.close()
    assert turned[0.0] > 0.3 and turned[0.15] < turned[0.0] - 0.05, turned   # 0.60 vs 0.48 rad here


def test_same_seed_same_trajectory_in_mujoco(episode):
    runs = []
    for _ in range(2):
        scene = episode.reset("go_to", seed=6)
        expert, poses = Expert(scene), []

        def act(st):
            poses.append((st.base_xy, st.yaw))
            if len(poses) > 8:
                raise StopIteration
            return expert.act(st)
        with pytest.raises(StopIteration):
            episode.run(act)
        runs.append(poses)
    assert runs[0] == runs[1]


def test_germ_expert_runs_one_episode_and_writes_its_video(tmp_path, capsys):
    from quard_sim.tasks.run_expert import main
    video = tmp_path / "d.mp4"
    rc = main(["--instruction", "Distinguish letter H normally with a trotting gait.", "--seed", "2",
               "--video", str(video)])
    assert rc == 0 and video.stat().st_size > 1000
    assert "success" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no known target"):
        main(["--instruction", "dance a little", "--no-video"])


def test_reset_with_a_gait_word_replaces_the_drawn_one_deterministically():
    from quard_sim.tasks.episode import Episode
    ep = Episode()
    try:
        a = ep.reset("go_to", seed=5, gait="bounding")
        b = ep.reset("go_to", seed=5, gait="bounding")
        assert a.spec.gait == "bounding" and "bounding" in a.instruction
        assert a.objects == b.objects and a.instruction == b.instruction
        with pytest.raises(ValueError, match="gait"):
            ep.reset("go_to", seed=5, gait="galloping")
    finally:
        ep.close()
