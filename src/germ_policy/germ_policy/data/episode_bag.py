"""One episode = one rosbag2 (mcap) directory.  The ONE place that knows the layout.

Both the live recorder (recorder_node) and the headless collector write through
``EpisodeBagWriter``, so a bag from the ROS graph and one from the collector
have the same topics, types and metadata.  Nothing here imports rclpy: the
recorder hands us raw CDR bytes from rclpy, the collector builds messages with
the rosbags typestore below.

Layout of a dataset folder::

    bags/<dataset>/
        <episode_id>/                   finished episode (renamed on clean close)
            metadata.yaml               rosbag2 metadata, custom_data = EpisodeMeta
            <episode_id>.mcap           zstd-compressed chunks
        .partial/<episode_id>/          episode being written; never read as data

Crash safety: a bag is written under ``.partial/`` and renamed into place
only after rosbags has closed the mcap (summary + footer) and written
metadata.yaml.  A SIGKILL mid-episode therefore leaves only a ``.partial``
directory, which readers ignore and ``clean_partials`` removes.
"""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np
from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

try:  # libyaml's C parser is ~20x faster than pure Python; opening many bags adds up
    from yaml import CSafeLoader as _YamlLoader, load as _yaml_load

    def _load_yaml(text: str):
        return _yaml_load(text, Loader=_YamlLoader)
except ImportError:  # PyYAML without libyaml: fall back to rosbags' own YAML package
    from ruamel.yaml import YAML

    def _load_yaml(text: str):
        return YAML(typ="safe").load(text)

from low_level_ctrl import command_space

# Topic -> message type, as fixed by SPEC.md.  /joint_targets is optional.
TOPICS: dict[str, str] = {
    "/camera/image_raw": "sensor_msgs/msg/Image",
    "/odom": "nav_msgs/msg/Odometry",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/instruction": "std_msgs/msg/String",
    "/high_level_command": "quard_msgs/msg/HighLevelCommand",
    "/episode/status": "quard_msgs/msg/EpisodeStatus",
    "/joint_targets": "quard_msgs/msg/JointTargets",
    "/expert_command": "quard_msgs/msg/HighLevelCommand",  # DAgger labels (collect --driver dagger)
}
OPTIONAL_TOPICS = frozenset({"/joint_targets", "/expert_command"})
REQUIRED_TOPICS = tuple(t for t in TOPICS if t not in OPTIONAL_TOPICS)
IMAGE_TOPIC, COMMAND_TOPIC, STATUS_TOPIC = "/camera/image_raw", "/high_level_command", "/episode/status"
ODOM_TOPIC = "/odom"
EXPERT_TOPIC = "/expert_command"

# quard_msgs/msg/EpisodeStatus state constants.
RUNNING, SUCCESS, FAILURE, TIMEOUT, IDLE = 0, 1, 2, 3, 4
OUTCOME_OF_STATE = {SUCCESS: "success", FAILURE: "failure", TIMEOUT: "timeout"}
SOURCES = ("demo", "auto", "eval")

PARTIAL_DIR = ".partial"
ROSBAG2_VERSION = 8  # what rosbag2 on ROS 2 Jazzy writes and reads
QUARD_MSGS = ("EpisodeStatus", "HighLevelCommand", "JointTargets")


class BagError(RuntimeError):
    """A bag that is missing, unfinished, truncated or not an episode bag."""


# --------------------------------------------------------------------------- types
def find_msg_dir() -> Path:
    """quard_msgs' .msg folder: ament index when installed, else the source tree."""
    candidates: list[Path] = []
    try:  # ament_index_python is part of the ROS wheels; absent is fine.
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory("quard_msgs")) / "msg")
    except Exception:  # noqa: BLE001 - package not installed or no ament index
        pass
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        candidates.append(Path(prefix) / "share" / "quard_msgs" / "msg")
    # germ_policy/germ_policy/data/episode_bag.py -> src/quard_msgs/msg
    candidates.append(Path(__file__).resolve().parents[3] / "quard_msgs" / "msg")
    for c in candidates:
        if all((c / f"{n}.msg").is_file() for n in QUARD_MSGS):
            return c
    raise BagError("cannot find quard_msgs/msg/*.msg (looked in: " + ", ".join(map(str, candidates)) + ")")


@lru_cache(maxsize=1)
def typestore():
    """A ROS 2 Jazzy typestore with the quard_msgs types registered from their .msg text."""
    store = get_typestore(Stores.ROS2_JAZZY)
    msg_dir = find_msg_dir()
    types: dict = {}
    for name in QUARD_MSGS:
        types.update(get_types_from_msg((msg_dir / f"{name}.msg").read_text(), f"quard_msgs/msg/{name}"))
    store.register(types)
    return store


def _cls(msgtype: str):
    return typestore().types[msgtype]


def serialize(msg: Any, msgtype: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msgtype))


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    return typestore().deserialize_cdr(data, msgtype)


# --------------------------------------------------------------------------- messages
def _header(stamp_ns: int, frame_id: str = ""):
    Time, Header = _cls("builtin_interfaces/msg/Time"), _cls("std_msgs/msg/Header")
    return Header(stamp=Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)), frame_id=frame_id)


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def image_msg(stamp: int, rgb: np.ndarray, frame_id: str = "head_camera"):
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"image must be HxWx3 uint8 rgb, got shape {rgb.shape}")
    h, w, _ = rgb.shape
    return _cls("sensor_msgs/msg/Image")(
        header=_header(stamp, frame_id), height=h, width=w, encoding="rgb8",
        is_bigendian=0, step=w * 3, data=rgb.reshape(-1))


def odom_msg(stamp: int, pos, quat_wxyz, lin_vel, ang_vel, frame_id="odom", child_frame_id="base_link"):
    """Odometry; velocities in the body frame as REP 105 wants (child frame)."""
    g = lambda n: _cls(f"geometry_msgs/msg/{n}")  # noqa: E731
    p, q, v, w = (np.asarray(x, dtype=float) for x in (pos, quat_wxyz, lin_vel, ang_vel))
    pose = g("Pose")(position=g("Point")(x=p[0], y=p[1], z=p[2]),
                     orientation=g("Quaternion")(x=q[1], y=q[2], z=q[3], w=q[0]))
    twist = g("Twist")(linear=g("Vector3")(x=v[0], y=v[1], z=v[2]), angular=g("Vector3")(x=w[0], y=w[1], z=w[2]))
    zero = np.zeros(36)
    return _cls("nav_msgs/msg/Odometry")(
        header=_header(stamp, frame_id), child_frame_id=child_frame_id,
        pose=g("PoseWithCovariance")(pose=pose, covariance=zero),
        twist=g("TwistWithCovariance")(twist=twist, covariance=zero.copy()))


def joint_state_msg(stamp: int, names: Iterable[str], position, velocity, effort=()):
    return _cls("sensor_msgs/msg/JointState")(
        header=_header(stamp), name=list(names), position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64), effort=np.asarray(effort, dtype=np.float64))


def joint_targets_msg(stamp: int, names: Iterable[str], position, kp=(), kd=()):
    return _cls("quard_msgs/msg/JointTargets")(
        header=_header(stamp), name=list(names), position=np.asarray(position, dtype=np.float64),
        kp=np.asarray(kp, dtype=np.float64), kd=np.asarray(kd, dtype=np.float64))


def string_msg(text: str):
    return _cls("std_msgs/msg/String")(data=text)


def command_msg(stamp: int, vec12) -> Any:
    """HighLevelCommand from a 12-vector (validated, not clamped: record what was sent)."""
    vec = command_space.validate(vec12)
    return _cls("quard_msgs/msg/HighLevelCommand")(
        header=_header(stamp), **{f: float(x) for f, x in zip(command_space.FIELDS, vec)})


def command_vector(msg: Any) -> np.ndarray:
    return command_space.to_vector(msg)


def status_msg(stamp: int, meta: "EpisodeMeta", state: int, elapsed: float, detail: str = ""):
    """EpisodeStatus; the reward is SPEC's sparse one: 1.0 on success, else 0.0."""
    return _cls("quard_msgs/msg/EpisodeStatus")(
        header=_header(stamp), episode_id=meta.episode_id, family=meta.family, instruction=meta.instruction,
        seed=int(meta.seed), state=int(state), reward=1.0 if state == SUCCESS else 0.0,
        elapsed=float(elapsed), source=meta.source, policy_checkpoint=meta.policy_checkpoint, detail=detail)


# --------------------------------------------------------------------------- metadata
@dataclass
class EpisodeMeta:
    """What a bag says about its episode (rosbag2 custom_data, all strings on disk)."""

    episode_id: str
    family: str = ""
    instruction: str = ""
    seed: int = 0
    source: str = "demo"          # demo | auto | eval
    policy_checkpoint: str = ""   # empty for expert episodes
    outcome: str = ""             # success | failure | timeout ("" while running)
    reward: float = 0.0           # sparse: 1.0 on success
    detail: str = ""              # why it ended
    driver: str = ""              # expert | perturbed | policy | live

    def check(self) -> "EpisodeMeta":
        if not self.episode_id or safe_name(self.episode_id) != self.episode_id:
            raise ValueError(f"episode_id must be a non-empty file-safe name, got {self.episode_id!r}")
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        return self

    def to_custom_data(self) -> dict[str, str]:
        return {f"germ.{k}": str(v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_custom_data(cls, data: dict[str, str] | None) -> "EpisodeMeta":
        data = data or {}
        if "germ.episode_id" not in data:
            raise BagError("metadata.yaml has no germ.* custom_data: not an episode bag")
        kw: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f"germ.{f.name}" in data:
                raw = data[f"germ.{f.name}"]
                kw[f.name] = int(raw) if f.type == "int" else float(raw) if f.type == "float" else raw
        return cls(**kw)


def safe_name(text: str) -> str:
    """A file-system safe episode id (letters, digits, - _ . only)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("._")[:120]


# --------------------------------------------------------------------------- writer
class EpisodeBagWriter:
    """Write one episode bag under ``root/.partial/<id>``; ``close`` renames it to ``root/<id>``.

    ``write_raw`` takes CDR bytes (the recorder), ``write`` a typestore message
    (the collector).  The log time of every message is its sim-time stamp.
    Use as a context manager: an exception aborts and deletes the partial bag.
    """

    def __init__(self, root: str | Path, meta: EpisodeMeta, compression: str = "zstd"):
        self.meta = meta.check()
        self.root = Path(root)
        self.final_path = self.root / meta.episode_id
        self.partial_path = self.root / PARTIAL_DIR / meta.episode_id
        if compression not in ("zstd", "none"):
            raise ValueError(f"compression must be 'zstd' or 'none', got {compression!r}")
        self.compression = compression
        self._writer: Writer | None = None
        self._conns: dict[str, Any] = {}
        self.counts: dict[str, int] = {t: 0 for t in TOPICS}

    def open(self) -> "EpisodeBagWriter":
        if self.final_path.exists():
            raise BagError(f"episode bag {self.final_path} exists already; refusing to overwrite")
        if self.partial_path.exists():  # left by a crashed run of the same episode
            shutil.rmtree(self.partial_path)
        self.partial_path.parent.mkdir(parents=True, exist_ok=True)
        store = typestore()
        w = Writer(self.partial_path, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP)
        if self.compression == "zstd":
            # STORAGE mode = zstd mcap chunk compression, decoded by every mcap reader.
            w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        w.open()
        # Register every topic up front so all bags list the same topics and types.
        self._conns = {t: w.add_connection(t, ty, typestore=store) for t, ty in TOPICS.items()}
        self._writer = w
        return self

    def write_raw(self, topic: str, stamp: int, data: bytes | memoryview) -> None:
        if self._writer is None:
            raise BagError("bag is not open")
        if topic not in self._conns:
            raise BagError(f"topic {topic!r} is not part of the episode bag layout {list(TOPICS)}")
        self._writer.write(self._conns[topic], int(stamp), data)
        self.counts[topic] += 1

    def write(self, topic: str, stamp: int, msg: Any) -> None:
        self.write_raw(topic, stamp, serialize(msg, TOPICS[topic]))

    def close(self, **meta_updates: Any) -> Path:
        """Store the final metadata, close the mcap cleanly and move the bag into place."""
        if self._writer is None:
            raise BagError("bag is not open")
        self.meta = dataclasses.replace(self.meta, **meta_updates).check()
        for k, v in self.meta.to_custom_data().items():
            self._writer.set_custom_data(k, v)
        self._writer.close()  # mcap summary/footer, then metadata.yaml (atomically)
        self._writer = None
        for f in self.partial_path.iterdir():  # data on disk before the rename makes it "finished"
            _fsync(f)
        os.replace(self.partial_path, self.final_path)  # atomic on one file system
        _fsync(self.root)
        return self.final_path

    def abort(self) -> None:
        """Drop the episode: nothing finished-looking is left behind."""
        if self._writer is not None:
            try:
                self._writer.abort()
            finally:
                self._writer = None
        shutil.rmtree(self.partial_path, ignore_errors=True)

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    def __enter__(self) -> "EpisodeBagWriter":
        return self.open() if self._writer is None else self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None or self._writer is not None:
            self.abort()  # an exception, or the caller never called close(): not an episode
        return False


def _fsync(path: Path) -> None:
    """Flush a file or directory entry to disk (best effort: some file systems refuse)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def clean_partials(root: str | Path) -> list[str]:
    """Remove unfinished bags left by crashed writers; returns their names."""
    partial = Path(root) / PARTIAL_DIR
    names = sorted(p.name for p in partial.iterdir()) if partial.is_dir() else []
    shutil.rmtree(partial, ignore_errors=True)
    return names


# --------------------------------------------------------------------------- reader
def list_episode_bags(roots: str | Path | Iterable[str | Path]) -> list[Path]:
    """Finished-looking episode bag directories under ``roots`` (a bag or a dataset folder each).

    A finished bag is a directory with metadata.yaml outside ``.partial``;
    whether its content is sound is for ``EpisodeBagReader`` to say.  Symlinked
    directories are followed.
    """
    if isinstance(roots, (str, Path)):
        roots = [roots]
    found: list[Path] = []
    for root in map(Path, roots):
        if not root.exists():
            raise FileNotFoundError(f"bag folder {root} does not exist")
        if (root / "metadata.yaml").is_file():
            found.append(root)
            continue
        # os.walk, not rglob: a dataset folder of symlinked bags (a subset of another one) is
        # followed; each real directory is entered once, so a symlink loop cannot hang it.
        seen: set[str] = set()
        bags = []
        for dirpath, dirnames, filenames in os.walk(root, followlinks=True):
            real = os.path.realpath(dirpath)
            if real in seen or PARTIAL_DIR in Path(dirpath).relative_to(root).parts:
                dirnames[:] = []
                continue
            seen.add(real)
            if "metadata.yaml" in filenames:
                bags.append(Path(dirpath) / "metadata.yaml")
        found.extend(meta.parent for meta in sorted(bags))
    return found


class EpisodeBagReader:
    """Open and validate one episode bag; decode its messages with rosbags.

    Validation: metadata.yaml with germ.* custom_data, an mcap file with its
    footer magic (a truncated file has none), the required topics and an mcap
    summary rosbags can open.  ``read_steps``
    decodes the camera and command topics, checking the data really is there.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not (self.path / "metadata.yaml").is_file():
            raise BagError(f"{self.path.name}: no metadata.yaml (unfinished or not a bag)")
        if PARTIAL_DIR in self.path.parts:
            raise BagError(f"{self.path.name}: is an unfinished (.partial) bag")
        try:
            info = _load_yaml((self.path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
            files = [self.path / Path(f).name for f in info["relative_file_paths"]]
            custom = info.get("custom_data")
        except Exception as exc:  # YAML or key errors: a damaged metadata file
            raise BagError(f"{self.path.name}: unreadable metadata.yaml: {exc}") from exc
        for f in files:
            if not f.is_file():
                raise BagError(f"{self.path.name}: storage file {f.name} is missing")
            if f.suffix == ".mcap":
                _check_mcap_ends(f, self.path.name)
        self.meta = EpisodeMeta.from_custom_data(custom)
        self._reader = Reader(self.path)
        try:
            self._reader.open()  # reads the mcap summary; fails on a damaged one
        except Exception as exc:
            raise BagError(f"{self.path.name}: corrupt storage: {exc}") from exc
        topics = self.topics
        for t in REQUIRED_TOPICS:
            if topics.get(t) != TOPICS[t]:
                self._reader.close()
                raise BagError(f"{self.path.name}: topic {t} ({TOPICS[t]}) missing or of type {topics.get(t)}")

    # -- summary
    @property
    def topics(self) -> dict[str, str]:
        return {c.topic: c.msgtype for c in self._reader.connections}

    @property
    def message_counts(self) -> dict[str, int]:
        return {c.topic: c.msgcount for c in self._reader.connections}

    @property
    def size_bytes(self) -> int:
        return sum(f.stat().st_size for f in self.path.iterdir() if f.is_file())

    @property
    def duration_s(self) -> float:
        return self._reader.duration / 1e9

    # -- messages
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, Any]]:
        """Yield (topic, log time ns, decoded message) in time order."""
        wanted = set(topics) if topics is not None else None
        conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
        if not conns:  # rosbags reads every topic when given none
            return
        try:
            for conn, t, raw in self._reader.messages(connections=conns):
                yield conn.topic, t, deserialize(raw, conn.msgtype)
        except BagError:
            raise
        except Exception as exc:  # decompression / CDR errors deep inside rosbags
            raise BagError(f"{self.path.name}: corrupt data: {exc}") from exc

    def read_steps(self, odom: bool = False) -> "EpisodeSteps":
        """Decode what training needs: frames, commands (one per policy tick), final status;
        with ``odom`` also the base poses (for the grounding labels)."""
        frames, frame_t, cmds, cmd_t, expert, final, start_t = [], [], [], [], [], None, None
        pose_t, pose = [], []
        topics = (IMAGE_TOPIC, COMMAND_TOPIC, STATUS_TOPIC, EXPERT_TOPIC) + ((ODOM_TOPIC,) if odom else ())
        for topic, t, msg in self.messages(topics):
            if topic == IMAGE_TOPIC:
                if msg.encoding != "rgb8":
                    raise BagError(f"{self.path.name}: image encoding {msg.encoding!r}, expected rgb8")
                frames.append(np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.width, 3))
                frame_t.append(t)
            elif topic == COMMAND_TOPIC:
                cmds.append(command_vector(msg))
                cmd_t.append(t)
            elif topic == EXPERT_TOPIC:
                expert.append(command_vector(msg))
            elif topic == ODOM_TOPIC:
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                pose.append((p.x, p.y, q.x, q.y, q.z, q.w))
                pose_t.append(t)
            else:                                     # episode status
                if start_t is None:                   # its elapsed time dates the episode's start
                    start_t = t - int(round(float(msg.elapsed) * 1e9))
                if msg.state in OUTCOME_OF_STATE:
                    final = msg
        if not frames or not cmds:
            raise BagError(f"{self.path.name}: no camera frames or no commands ({len(frames)} / {len(cmds)})")
        if final is None:
            raise BagError(f"{self.path.name}: no final episode status (success / failure / timeout)")
        if expert and len(expert) != len(cmds):  # a label per executed command, or no labels at all
            raise BagError(f"{self.path.name}: {len(expert)} {EXPERT_TOPIC} labels for {len(cmds)} commands")
        return EpisodeSteps(
            frames=np.stack(frames), frame_t=np.asarray(frame_t, dtype=np.int64),
            commands=np.stack(cmds).astype(np.float32), command_t=np.asarray(cmd_t, dtype=np.int64),
            reward=float(final.reward), outcome=OUTCOME_OF_STATE[final.state],
            expert_commands=np.stack(expert).astype(np.float32) if expert else None,
            odom_t=np.asarray(pose_t, dtype=np.int64) if odom else None,
            odom_pose=np.asarray(pose, dtype=np.float64).reshape(-1, 6) if odom else None,
            start_t=int(start_t) if start_t is not None else int(frame_t[0]))

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> "EpisodeBagReader":
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False


@dataclass
class EpisodeSteps:
    frames: np.ndarray      # [F, H, W, 3] uint8, 10 Hz camera
    frame_t: np.ndarray     # [F] ns
    commands: np.ndarray    # [T, 12] float32, one per policy tick
    command_t: np.ndarray   # [T] ns
    reward: float
    outcome: str
    expert_commands: np.ndarray | None = None  # [T, 12] DAgger labels of the same ticks, if recorded
    odom_t: np.ndarray | None = None           # [P] ns, with read_steps(odom=True)
    odom_pose: np.ndarray | None = None        # [P, 6] x, y and the orientation quaternion x, y, z, w
    start_t: int = 0                           # ns, the episode's start (its first status, less elapsed)

    def frame_index_per_step(self) -> np.ndarray:
        """For each command, the latest frame at or before it (the first frame if none yet)."""
        idx = np.searchsorted(self.frame_t, self.command_t, side="right") - 1
        return np.clip(idx, 0, len(self.frame_t) - 1)


MCAP_MAGIC = b"\x89MCAP0\r\n"


def _check_mcap_ends(path: Path, name: str) -> None:
    """A cleanly closed mcap ends with the magic bytes; a truncated one does not."""
    size = path.stat().st_size
    if size < 2 * len(MCAP_MAGIC):
        raise BagError(f"{name}: {path.name} is truncated ({size} bytes)")
    with path.open("rb") as f:
        head = f.read(len(MCAP_MAGIC))
        f.seek(-len(MCAP_MAGIC), os.SEEK_END)
        tail = f.read()
    if head != MCAP_MAGIC or tail != MCAP_MAGIC:
        raise BagError(f"{name}: {path.name} is truncated or not mcap (no closing magic)")
