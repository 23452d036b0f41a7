"""Start the GeRM node graph as separate processes, as a launch file would.

`ros2 launch germ_policy germ.launch.py` does the same on a full ROS 2
install; here ros2cli/launch are not on PyPI, so `./germ up` uses this.
Every child runs in its own session with PR_SET_PDEATHSIG, so neither
Ctrl-C nor a SIGKILL of the launcher leaves a node behind; a small reaper
process finishes off a node whose shutdown hangs after the launcher died.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve()
while ROOT.parent != ROOT and not (ROOT / "germ").exists():  # the workspace root
    ROOT = ROOT.parent

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def executable(package: str, name: str) -> Path:
    """The console script that `ros2 run PACKAGE NAME` would run."""
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(ROOT / "install" / package)
    for prefix in prefixes:
        path = prefix / "lib" / package / name
        if path.exists():
            return path
    raise FileNotFoundError(f"no executable {package}/{name}; run ./germ setup")


@dataclass
class NodeSpec:
    package: str
    executable: str
    params: dict[str, object] = field(default_factory=dict)
    name: str = ""

    def argv(self) -> list[str]:
        args = [sys.executable, str(executable(self.package, self.executable)), "--ros-args"]
        for key, value in self.params.items():
            if isinstance(value, bool):
                value = "true" if value else "false"
            elif isinstance(value, str):
                value = json.dumps(value)   # quoted YAML: empty, "yes", "1.0" stay strings
            args += ["-p", f"{key}:={value}"]
        return args


class Graph:
    """A set of node processes that start together and stop together."""

    def __init__(self, nodes: list[NodeSpec], log_dir: Path | None = None, quiet: bool = False):
        self.nodes = nodes
        self.log_dir = log_dir
        self.quiet = quiet
        self.procs: list[tuple[NodeSpec, subprocess.Popen]] = []

    def start(self) -> "Graph":
        for spec in self.nodes:
            out = None
            if self.log_dir is not None:
                self.log_dir.mkdir(parents=True, exist_ok=True)
                out = open(self.log_dir / f"{spec.name or spec.executable}.log", "w")
            elif self.quiet:
                out = subprocess.DEVNULL
            proc = subprocess.Popen(spec.argv(), stdout=out, stderr=subprocess.STDOUT if out else None,
                                    start_new_session=True, preexec_fn=_die_with_parent)
            self.procs.append((spec, proc))
        self._start_reaper()
        return self

    def _start_reaper(self) -> None:
        # PDEATHSIG only sends SIGTERM; a node whose shutdown then hangs would outlive a
        # SIGKILLed launcher.  The reaper (its own session: Ctrl-C does not reach it) outlives
        # the launcher and escalates to SIGKILL.
        pids = [str(p.pid) for _, p in self.procs]
        subprocess.Popen([sys.executable, "-m", "germ_policy.launcher", "--reap", str(os.getpid()), *pids],
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)

    def dead(self) -> list[str]:
        """Names of nodes that exited on their own."""
        return [f"{s.executable} (exit {p.returncode})" for s, p in self.procs if p.poll() is not None]

    def stop(self, timeout: float = 5.0) -> None:
        """SIGINT (clean rclpy shutdown), then SIGTERM, then SIGKILL."""
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            alive = [p for _, p in self.procs if p.poll() is None]
            if not alive:
                break
            for p in alive:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for p in alive:
                try:
                    p.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass

    def __enter__(self) -> "Graph":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def reap(parent: int, pids: list[int], grace_s: float = 5.0, poll_s: float = 0.2) -> None:
    """Wait until ``parent`` dies (or every node is gone); then SIGTERM the nodes' process
    groups and SIGKILL what is left after ``grace_s``."""
    def alive() -> list[int]:
        left = []
        for pid in pids:
            try:
                state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if state != "Z":
                left.append(pid)
        return left

    while os.getppid() == parent and alive():
        time.sleep(poll_s)
    for sig, wait in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 0.0)):
        for pid in alive():
            try:
                os.killpg(pid, sig)
            except (ProcessLookupError, PermissionError):
                pass
        deadline = time.monotonic() + wait
        while alive() and time.monotonic() < deadline:
            time.sleep(poll_s)


def graph_nodes(driver: str = "none", checkpoint: str = "", record: str = "", family: str = "go_to",
                seed: int = 0, rtf: float = 1.0, video: str = "", source: str = "eval",
                instruction: str = "", split: str = "seen") -> list[NodeSpec]:
    """The standard graph: sim + locomotion [+ expert | policy] [+ recorder]."""
    sim = NodeSpec("quard_sim", "sim_node", {"family": family, "seed": seed, "rtf": rtf, "source": source,
                                             "split": split}, "sim")
    if instruction:
        sim.params["instruction"] = instruction
    if video:
        sim.params["video_path"] = video
    nodes = [sim, NodeSpec("low_level_ctrl", "locomotion_node", {"use_sim_time": True}, "locomotion")]
    if driver == "expert":
        nodes.append(NodeSpec("quard_sim", "expert_node", {"use_sim_time": True}, "expert"))
    elif driver == "policy":
        nodes.append(NodeSpec("germ_policy", "policy_node", {"use_sim_time": True, "checkpoint": checkpoint}, "policy"))
    elif driver != "none":
        raise ValueError(f"unknown driver '{driver}' (expert, policy, none)")
    if record:
        nodes.append(NodeSpec("germ_policy", "recorder_node",
                              {"use_sim_time": True, "output_dir": record, "source": source,
                               "policy_checkpoint": checkpoint}, "recorder"))
    sim.params["wait_for_nodes"] = ",".join(n.name for n in nodes[1:])   # no episode step before they are up
    return nodes


def main_up(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="germ up", description=__doc__.splitlines()[0])
    ap.add_argument("--driver", default="none", choices=["none", "expert", "policy"],
                    help="what publishes /high_level_command (none: you do)")
    ap.add_argument("--checkpoint", default="", help="policy checkpoint directory (--driver policy)")
    ap.add_argument("--record", default="", help="write one rosbag2 per episode into this folder")
    ap.add_argument("--family", default="go_to")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rtf", type=float, default=1.0, help="real-time factor; 0 = as fast as possible")
    ap.add_argument("--log-dir", default="", help="write each node's output to a file here")
    args = ap.parse_args(argv)
    nodes = graph_nodes(args.driver, args.checkpoint, args.record, args.family, args.seed, args.rtf)
    graph = Graph(nodes, Path(args.log_dir) if args.log_dir else None)
    print(f"germ up: starting {', '.join(n.name for n in nodes)} (Ctrl-C stops all)", flush=True)
    # Ctrl-C and SIGTERM stop the graph.  Set SIGINT explicitly: a shell starts background jobs
    # with SIGINT ignored, and Python then installs no KeyboardInterrupt handler of its own.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    graph.start()
    try:
        while True:
            dead = graph.dead()
            if dead:
                print(f"germ up: node exited: {', '.join(dead)}; stopping the graph", file=sys.stderr)
                return 1
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("\ngerm up: stopping", flush=True)
        return 0
    finally:
        graph.stop()


if __name__ == "__main__" and sys.argv[1:2] == ["--reap"]:   # the reaper of Graph._start_reaper
    reap(int(sys.argv[2]), [int(p) for p in sys.argv[3:]])
