import numpy as np
import pytest

from germ_policy.policy_runtime import FrameHistory, ImageError, PolicyRuntime, RuntimeConfig, decode_image
from low_level_ctrl import command_space as cs


class RecordingPolicy:
    """Test double: remembers what it was shown, answers a fixed walking command."""
    history = 3

    def __init__(self):
        self.calls, self.resets = [], 0
        self.vec = cs.STAND.copy()
        self.vec[0] = 0.8

    def reset(self):
        self.resets += 1

    def act(self, images, instruction):
        self.calls.append((images.copy(), instruction))
        return np.zeros(12, np.int64), self.vec


def frame(value, h=8, w=8):
    return np.full((h, w, 3), value, np.uint8)


def test_decode_handles_encodings_padding_and_resizing():
    rgb = np.random.default_rng(0).integers(0, 255, (4, 5, 3), dtype=np.uint8)
    assert np.array_equal(decode_image(5, 4, "rgb8", 15, rgb.tobytes()), rgb)
    bgr = rgb[..., ::-1].copy()
    assert np.array_equal(decode_image(5, 4, "bgr8", 15, bgr.tobytes()), rgb)
    padded = np.zeros((4, 16), np.uint8)          # step larger than width*3
    padded[:, :15] = rgb.reshape(4, 15)
    assert np.array_equal(decode_image(5, 4, "rgb8", 16, padded.tobytes()), rgb)
    assert decode_image(5, 4, "rgb8", 15, rgb.tobytes(), size=(8, 10)).shape == (8, 10, 3)
    assert decode_image(5, 4, "mono8", 5, bytes(20)).shape == (4, 5, 3)


@pytest.mark.parametrize("args, message", [
    ((5, 4, "rgb8", 15, bytes(30)), "truncated"),
    ((5, 4, "yuv422", 10, bytes(40)), "unsupported encoding"),
    ((0, 4, "rgb8", 0, b""), "empty"),
    ((5, 4, "rgb8", 10, bytes(60)), "step"),
])
def test_malformed_images_are_refused_with_a_reason(args, message):
    with pytest.raises(ImageError, match=message):
        decode_image(*args)


def test_runtime_stands_until_it_has_an_instruction_and_an_image():
    pol = RecordingPolicy()
    rt = PolicyRuntime(pol, RuntimeConfig(stale_after=1.0, image_size=(8, 8)))
    assert np.allclose(rt.decide(0.0), cs.stand()) and rt.last_reason == "no instruction"
    rt.set_instruction("Go to the red cube.")
    assert np.allclose(rt.decide(0.1), cs.stand()) and rt.last_reason == "no image yet"
    rt.add_frame(frame(1), 0.2)
    assert rt.decide(0.3)[0] == pytest.approx(0.8)
    images, text = pol.calls[-1]
    assert images.shape == (3, 8, 8, 3) and text == "Go to the red cube."
    assert np.all(images == 1), "history must be padded with the first frame"


def test_history_holds_one_frame_per_decision_oldest_first():
    pol = RecordingPolicy()
    rt = PolicyRuntime(pol, RuntimeConfig(image_size=(8, 8)))
    rt.set_instruction("a")
    # camera at 10 Hz, decisions at 5 Hz: only the newest frame of each tick counts
    for tick, values in enumerate([(1,), (2, 3), (4, 5), (6, 7)]):
        for v in values:
            rt.add_frame(frame(v), 0.2 * tick)
        rt.decide(0.2 * tick)
    assert [int(im[0, 0, 0]) for im in pol.calls[0][0]] == [1, 1, 1]
    assert [int(im[0, 0, 0]) for im in pol.calls[-1][0]] == [3, 5, 7]


def test_the_first_frame_of_each_period_is_due_for_a_decision():
    """policy_node decides on these frames as they arrive: every second one of a 10 Hz camera
    at 5 Hz, whatever the stamps' jitter; a new instruction or a clock gone back starts again."""
    rt = PolicyRuntime(RecordingPolicy(), RuntimeConfig(image_size=(8, 8), period=0.2))
    rt.set_instruction("a")
    jitter = [0.0, 0.004, -0.003, 0.002, 0.0, -0.004, 0.003, 0.001, 0.0, 0.002]
    stamps = [1.0 + 0.1 * i + j for i, j in enumerate(jitter)]
    assert [rt.frame_due(s) for s in stamps] == [True, False] * 5
    assert [rt.frame_due(s) for s in (2.5, 2.6, 2.7)] == [True, False, True]   # a dropped frame
    rt.set_instruction("b")
    assert rt.frame_due(2.75)                        # at once after a new instruction
    assert rt.frame_due(0.3) and not rt.frame_due(0.4) and rt.frame_due(0.5)   # simulator restarted


def test_a_strided_history_decides_on_frames_stride_ticks_apart():
    """history_offsets (4, 2, 0), i.e. history_stride=2, as the dataset's windows: ticks t-4,
    t-2, t; the first frame pads."""
    pol = RecordingPolicy()
    pol.history_offsets = (4, 2, 0)
    rt = PolicyRuntime(pol, RuntimeConfig(image_size=(8, 8)))
    rt.set_instruction("a")
    for tick in range(7):
        rt.add_frame(frame(tick + 1), 0.2 * tick)
        rt.decide(0.2 * tick)
    seen = [[int(im[0, 0, 0]) for im in call[0]] for call in pol.calls]
    assert seen[0] == [1, 1, 1] and seen[2] == [1, 1, 3] and seen[3] == [1, 2, 4] and seen[6] == [3, 5, 7]
    h = FrameHistory((4, 2, 0))
    assert len(h) == 0 and h.push(frame(1)).shape == (3, 8, 8, 3) and len(h) == 5
    with pytest.raises(ValueError, match="ticks"):
        FrameHistory((2, -1))


def test_an_uneven_history_matches_the_datasets_state_windows():
    """history_ticks (5, 2, 1, 0): each decision sees the frames of the dataset's state window."""
    from germ_policy.data.dataset import state_windows
    ticks = (5, 2, 1, 0)
    pol = RecordingPolicy()
    pol.history_offsets = ticks
    rt = PolicyRuntime(pol, RuntimeConfig(image_size=(8, 8)))
    rt.set_instruction("a")
    for tick in range(9):
        rt.add_frame(frame(tick), 0.2 * tick)
        rt.decide(0.2 * tick)
    windows, span = state_windows(9, len(ticks), ticks=ticks)
    assert span == 1
    assert [[int(im[0, 0, 0]) for im in call[0]] for call in pol.calls] == windows[:, :len(ticks)].tolist()


def test_deciding_at_twice_the_bags_rate_keeps_the_history_a_tick_apart():
    """At 10 Hz (period 0.1 s) every decision reads frames 0.2 s apart, as the 5 Hz bags'
    windows: the frames of decisions n, n-2, n-4, not n, n-1, n-2."""
    pol = RecordingPolicy()
    rt = PolicyRuntime(pol, RuntimeConfig(image_size=(8, 8), period=0.1))
    rt.set_instruction("a")
    for n in range(8):
        rt.add_frame(frame(n + 1), 0.1 * n)
        rt.decide(0.1 * n)
    seen = [[int(im[0, 0, 0]) for im in call[0]] for call in pol.calls]
    assert len(seen) == 8
    assert seen[3] == [1, 2, 4] and seen[6] == [3, 5, 7] and seen[7] == [4, 6, 8]
    h = FrameHistory((4, 2, 0), every=2)
    assert h.offsets == (8, 4, 0)
    assert rt.history_note == ""
    # 3 Hz (a slow machine): one frame per decision, and a note that says the span differs
    slow = PolicyRuntime(RecordingPolicy(), RuntimeConfig(image_size=(8, 8), period=1 / 3))
    assert slow.frames.offsets == (2, 1, 0) and "1.67x" in slow.history_note
    with pytest.raises(ValueError, match="period"):
        PolicyRuntime(RecordingPolicy(), RuntimeConfig(image_size=(8, 8), period=0.0))


def test_a_new_instruction_clears_the_history():
    pol = RecordingPolicy()
    rt = PolicyRuntime(pol, RuntimeConfig(image_size=(8, 8)))
    rt.set_instruction("a")
    rt.add_frame(frame(4), 0.0)
    rt.decide(0.0)
    rt.set_instruction("b")
    assert pol.resets == 2 and rt.last_image_time is None
    rt.add_frame(frame(9), 1.0)
    rt.decide(1.0)
    assert [int(im[0, 0, 0]) for im in pol.calls[-1][0]] == [9, 9, 9]


def test_stale_images_and_ended_episodes_make_the_robot_stand():
    pol = RecordingPolicy()
    rt = PolicyRuntime(pol, RuntimeConfig(stale_after=1.0, image_size=(8, 8)))
    rt.set_instruction("a")
    rt.add_frame(frame(1), 0.0)
    assert rt.decide(0.9)[0] > 0
    assert np.allclose(rt.decide(1.5), cs.stand()) and "stale" in rt.last_reason
    rt.add_frame(frame(1), 1.6)
    rt.end_episode()
    assert np.allclose(rt.decide(1.7), cs.stand()) and rt.last_reason == "episode over"


def test_a_malformed_image_is_refused_and_keeps_the_history():
    pol = RecordingPolicy()
    rt = PolicyRuntime(pol, RuntimeConfig(image_size=(8, 8)))
    rt.set_instruction("a")
    rt.add_frame(frame(5), 0.0)
    assert "truncated" in rt.add_image(8, 8, "rgb8", 24, bytes(10), 0.1)
    assert rt.last_image_time == 0.0 and int(rt.latest[0, 0, 0]) == 5
    assert rt.add_image(16, 16, "rgb8", 48, bytes(16 * 48), 0.2) is None   # wrong size: resized
    rt.decide(0.2)
    assert pol.calls[-1][0].shape == (3, 8, 8, 3)


def test_terminate_is_a_claim_it_stands_until_the_next_instruction():
    pol = RecordingPolicy()
    rt = PolicyRuntime(pol, RuntimeConfig(image_size=(8, 8)))
    rt.set_instruction("a")
    rt.add_frame(frame(1), 0.0)
    pol.vec = pol.vec.copy()
    pol.vec[cs.INDEX["terminate"]] = 1.0
    assert rt.decide(0.0)[cs.INDEX["terminate"]] == 1.0
    pol.vec[cs.INDEX["terminate"]] = 0.0           # the policy changes its mind: ignored
    rt.add_frame(frame(2), 0.2)
    later = rt.decide(0.2)
    assert later[cs.INDEX["terminate"]] == 1.0 and np.all(later[:3] == 0.0) and rt.last_reason == "terminated"
    assert len(pol.calls) == 1
    rt.set_instruction("b")
    rt.add_frame(frame(3), 0.4)
    assert rt.decide(0.4)[0] > 0 and rt.decide(0.4)[cs.INDEX["terminate"]] == 0.0


class EgoPolicy(RecordingPolicy):
    """Test double of a policy that reads its own motion (GermConfig.ego_motion)."""
    ego_motion = True

    def act(self, images, instruction, poses=None):
        self.calls.append((images.copy(), instruction, None if poses is None else poses.copy()))
        return np.zeros(12, np.int64), self.vec


def test_an_ego_motion_policy_gets_the_pose_of_each_history_frame():
    pol = EgoPolicy()
    rt = PolicyRuntime(pol, RuntimeConfig(stale_after=1.0, image_size=(8, 8)))
    rt.set_instruction("Stop the red ball.")
    rt.add_frame(frame(1), 0.0)
    assert np.allclose(rt.decide(0.0), cs.stand()) and rt.last_reason == "no odometry yet"
    for tick in range(1, 4):
        rt.add_odometry(float(tick), -float(tick), 0.1 * tick, 0.2 * tick)
        rt.add_odometry(99.0, 99.0, 0.0, 0.2 * tick + 0.01)   # after the frame: not its pose
        rt.add_frame(frame(tick), 0.2 * tick + 0.01)
        rt.add_odometry(float(tick) + 0.5, 0.0, 0.0, 0.2 * tick + 0.02)
        rt.decide(0.2 * tick + 0.02)
    images, _, poses = pol.calls[-1]
    assert [int(im[0, 0, 0]) for im in images] == [1, 2, 3]
    assert np.allclose(poses, [[99, 99, 0]] * 3), "each frame keeps the pose that was newest when it came"
    rt.set_instruction("again")
    rt.add_odometry(1.0, 2.0, 0.3, 1.0)
    rt.add_frame(frame(5), 1.0)
    rt.decide(1.0)
    assert np.allclose(pol.calls[-1][2], [[1.0, 2.0, 0.3]] * 3), "a new instruction starts the poses afresh"


def test_stale_or_non_finite_odometry_makes_an_ego_motion_policy_stand():
    pol = EgoPolicy()
    rt = PolicyRuntime(pol, RuntimeConfig(stale_after=1.0, image_size=(8, 8)))
    rt.set_instruction("a")
    assert "not finite" in rt.add_odometry(float("nan"), 0.0, 0.0, 0.0)
    rt.add_odometry(0.0, 0.0, 0.0, 0.0)
    rt.add_frame(frame(1), 1.4)
    assert np.allclose(rt.decide(1.5), cs.stand()) and rt.last_reason.startswith("odometry stale")
    rt.add_odometry(0.0, 0.0, 0.0, 1.5)
    rt.add_frame(frame(2), 1.5)
    assert rt.decide(1.5)[0] == pytest.approx(0.8) and len(pol.calls) == 1


def test_a_policy_of_images_and_language_is_not_given_poses():
    pol = RecordingPolicy()      # its act takes no poses: calling it with some would raise
    rt = PolicyRuntime(pol, RuntimeConfig(image_size=(8, 8)))
    rt.set_instruction("a")
    rt.add_frame(frame(1), 0.0)
    assert rt.decide(0.0)[0] == pytest.approx(0.8) and not rt.ego_motion


def test_yaw_from_a_ros_quaternion():
    from germ_policy.policy_runtime import yaw_from_quaternion
    for yaw in (-2.5, -0.3, 0.0, 1.0, 3.0):
        assert yaw_from_quaternion(0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)) == pytest.approx(yaw)


class ForcedPolicy(RecordingPolicy):
    """Test double that decodes like GermPolicy.act: forced bins are taken, the rest its own."""

    def act(self, images, instruction, forced=None):
        from germ_policy import action_tokenizer
        self.calls.append((images.copy(), instruction, forced))
        bins = action_tokenizer.encode(self.vec)
        for d, b in (forced or {}).items():
            bins[d] = b
        return bins, action_tokenizer.decode(bins)


def test_forced_bins_reach_the_policy_or_only_replace_its_command():
    from germ_policy import action_tokenizer
    vy = cs.INDEX["vy"]
    forced = {vy: action_tokenizer.NUM_BINS - 1}      # the expert steps left at full speed
    for feed in (True, False):
        pol = ForcedPolicy()
        rt = PolicyRuntime(pol, RuntimeConfig(image_size=(8, 8)))
        rt.set_instruction("a")
        rt.add_frame(frame(1), 0.0)
        vec = rt.decide(0.0, forced=forced, feed_forced=feed)
        assert vec[vy] == pytest.approx(cs.HIGH[vy]) and vec[0] == pytest.approx(0.8, abs=0.01)
        assert pol.calls[-1][2] == (forced if feed else None)   # replaced: the policy decoded freely
        rt.add_frame(frame(2), 0.2)
        assert rt.decide(0.2)[vy] == pytest.approx(0.0, abs=0.01) and pol.calls[-1][2] is None
