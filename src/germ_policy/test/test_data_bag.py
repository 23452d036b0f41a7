"""Episode bags: layout, metadata, crash safety, and decoding by third-party readers."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from germ_policy.data import episode_bag as eb

from episode_fixtures import SEC, episode_stream, write_episode


def test_round_trip_keeps_metadata_topics_and_data(tmp_path):
    path = write_episode(tmp_path, "ep_1", source="auto", family="stop", final=eb.FAILURE, seed=3)
    assert path == tmp_path / "ep_1"
    with eb.EpisodeBagReader(path) as r:
        assert r.meta.outcome == "failure" and r.meta.reward == 0.0
        assert (r.meta.family, r.meta.source, r.meta.seed) == ("stop", "auto", 3)
        assert r.topics == eb.TOPICS
        counts = r.message_counts
        assert counts["/camera/image_raw"] == 20 and counts["/high_level_command"] == 10
        assert counts["/odom"] == counts["/joint_states"] == 100
        steps = r.read_steps()
    assert steps.frames.shape == (20, 32, 32, 3) and steps.frames.dtype == np.uint8
    assert list(steps.frames[:, 0, 0, 0]) == list(range(20))  # frame k carries k
    assert steps.outcome == "failure" and steps.reward == 0.0
    assert steps.commands.shape == (10, 12) and steps.commands[-1, -1] == 1.0
    # Commands come at 5 Hz, frames at 10 Hz: step i sees frame 2i.
    assert list(steps.frame_index_per_step()) == [2 * i for i in range(10)]


def test_log_time_is_the_header_stamp(tmp_path):
    path = write_episode(tmp_path, "ep")
    with eb.EpisodeBagReader(path) as r:
        for topic, t, msg in r.messages(["/camera/image_raw", "/odom"]):
            assert t == eb.stamp_ns(msg.header)


def test_type_hashes_match_rosidl(tmp_path):
    """rosbags' hash of our .msg registration equals what rosidl generated for quard_msgs."""
    msg_dir = eb.find_msg_dir()
    for name in eb.QUARD_MSGS:
        generated = msg_dir / f"{name}.json"
        if not generated.exists():
            pytest.fail(f"{generated} missing: quard_msgs is not built (./germ setup)")
        hashes = {h["type_name"]: h["hash_string"] for h in json.loads(generated.read_text())["type_hashes"]}
        assert eb.typestore().hash_rihs01(f"quard_msgs/msg/{name}") == hashes[f"quard_msgs/msg/{name}"]


def test_unclosed_bag_never_looks_finished(tmp_path):
    meta = eb.EpisodeMeta("ep_x", family="go_to")
    with pytest.raises(RuntimeError, match="boom"):
        with eb.EpisodeBagWriter(tmp_path, meta) as w:
            for topic, stamp, msg in episode_stream(meta, seconds=0.5):
                w.write(topic, stamp, msg)
            raise RuntimeError("boom")
    assert not (tmp_path / "ep_x").exists()
    assert eb.list_episode_bags(tmp_path) == []
    # Leaving the block without close() (e.g. the episode was cut short) drops it too.
    with eb.EpisodeBagWriter(tmp_path, meta) as w:
        w.write("/instruction", 0, eb.string_msg("x"))
    assert eb.list_episode_bags(tmp_path) == [] and not (tmp_path / eb.PARTIAL_DIR / "ep_x").exists()


def test_sigkilled_writer_leaves_only_a_partial(tmp_path):
    """A process killed while writing leaves a .partial directory, never a finished bag."""
    script = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {str(__import__('pathlib').Path(__file__).parent)!r})
        from episode_fixtures import episode_stream
        from germ_policy.data import episode_bag as eb
        meta = eb.EpisodeMeta("ep_k", family="go_to")
        w = eb.EpisodeBagWriter({str(tmp_path)!r}, meta).open()
        for i, (topic, stamp, msg) in enumerate(episode_stream(meta, seconds=3.0)):
            w.write(topic, stamp, msg)
            if i == 400:
                os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert proc.returncode == -9, proc.stderr.decode()
    assert (tmp_path / eb.PARTIAL_DIR / "ep_k").is_dir()
    assert eb.list_episode_bags(tmp_path) == []
    with pytest.raises(eb.BagError, match="unfinished|metadata"):
        eb.EpisodeBagReader(tmp_path / eb.PARTIAL_DIR / "ep_k")
    # Re-collecting the same episode replaces the leftover.
    write_episode(tmp_path, "ep_k")
    assert eb.list_episode_bags(tmp_path) == [tmp_path / "ep_k"]
    assert eb.clean_partials(tmp_path) == []


def test_a_folder_of_symlinked_bags_is_a_dataset_and_a_symlink_loop_ends(tmp_path):
    """A subset of a dataset made of symlinks (half its episodes, say) lists those bags; a link
    back to the folder is entered once, and a symlinked .partial stays unfinished."""
    full = tmp_path / "full"
    for name in ("ep_a", "ep_b", "ep_c"):
        write_episode(full, name)
    subset = tmp_path / "subset"
    subset.mkdir()
    for name in ("ep_a", "ep_c"):
        (subset / name).symlink_to(full / name, target_is_directory=True)
    (subset / "loop").symlink_to(subset, target_is_directory=True)
    write_episode(full / eb.PARTIAL_DIR, "ep_p")
    (subset / eb.PARTIAL_DIR).symlink_to(full / eb.PARTIAL_DIR, target_is_directory=True)
    assert eb.list_episode_bags(subset) == [subset / "ep_a", subset / "ep_c"]   # no loop, no .partial
    assert eb.list_episode_bags(full) == [full / "ep_a", full / "ep_b", full / "ep_c"]


@pytest.mark.parametrize("cut", [0.5, 0.99])
def test_truncated_bag_is_refused_by_name(tmp_path, cut):
    path = write_episode(tmp_path, "ep_t")
    mcap = path / "ep_t.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(eb.BagError, match="ep_t.*truncated"):
        eb.EpisodeBagReader(path)


def test_missing_metadata_or_foreign_bag_is_refused(tmp_path):
    path = write_episode(tmp_path, "ep_m")
    text = (path / "metadata.yaml").read_text()
    (path / "metadata.yaml").write_text(text.replace("germ.episode_id", "other.key"))
    with pytest.raises(eb.BagError, match="not an episode bag"):
        eb.EpisodeBagReader(path)
    (path / "metadata.yaml").write_text("rosbag2_bagfile_information: [")
    with pytest.raises(eb.BagError, match="metadata"):
        eb.EpisodeBagReader(path)


def test_writer_refuses_bad_input(tmp_path):
    write_episode(tmp_path, "ep_o")
    with pytest.raises(eb.BagError, match="exists"):
        eb.EpisodeBagWriter(tmp_path, eb.EpisodeMeta("ep_o")).open()
    with pytest.raises(ValueError, match="source"):
        eb.EpisodeBagWriter(tmp_path, eb.EpisodeMeta("ep_s", source="human"))
    with pytest.raises(ValueError, match="file-safe"):
        eb.EpisodeBagWriter(tmp_path, eb.EpisodeMeta("../escape"))
    with eb.EpisodeBagWriter(tmp_path, eb.EpisodeMeta("ep_b")) as w:
        with pytest.raises(eb.BagError, match="not part of the episode bag layout"):
            w.write_raw("/tf", 0, b"")
        with pytest.raises(ValueError, match="HxWx3"):
            eb.image_msg(0, np.zeros((4, 4), np.uint8))
        with pytest.raises(eb.command_space.InvalidCommand):
            eb.command_msg(0, [float("nan")] * 12)


def test_plain_rosbags_and_mcap_libraries_decode_the_bag(tmp_path):
    """Independent of the project's code: rosbags AnyReader and mcap + mcap-ros2-support."""
    path = write_episode(tmp_path, "ep_3p", seed=5)
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        # The bag carries its own message definitions: no registration of quard_msgs needed.
        seen = {}
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            seen.setdefault(conn.topic, []).append(msg)
    assert seen["/episode/status"][-1].state == eb.SUCCESS
    assert seen["/camera/image_raw"][3].encoding == "rgb8" and seen["/camera/image_raw"][3].data[0] == 3

    with open(path / "ep_3p.mcap", "rb") as f:
        mreader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = mreader.get_summary()
        topics = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        cmds = [m for _, ch, _, m in mreader.iter_decoded_messages(topics=["/high_level_command"])]
        metadata = {m.name: m.metadata for m in mreader.iter_metadata()}
    assert topics == eb.TOPICS
    assert len(cmds) == 10 and cmds[-1].terminate == 1.0
    assert "germ.outcome: success" in metadata["rosbag2"]["serialized_metadata"]


def test_a_recording_that_starts_late_still_dates_the_episode_start(tmp_path):
    """The first episode status's elapsed time says when the episode began (the stop ball's
    grounding labels need it), even when a recorder missed the first second."""
    meta = eb.EpisodeMeta("late", family="stop", instruction="Stop the red ball.", seed=3, source="demo")
    with eb.EpisodeBagWriter(tmp_path, meta) as w:
        for topic, stamp, msg in episode_stream(meta, seconds=3.0):
            if stamp >= SEC + SEC:                        # the first second (t0 = 1 s) is lost
                w.write(topic, stamp, msg)
        w.close(outcome="success", reward=1.0)
    with eb.EpisodeBagReader(tmp_path / "late") as r:
        steps = r.read_steps()
    assert steps.frame_t[0] == 2 * SEC
    assert steps.start_t == SEC
    with eb.EpisodeBagReader(write_episode(tmp_path, "whole")) as r:
        assert r.read_steps().start_t == SEC
