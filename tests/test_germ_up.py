"""Ctrl-C of `./germ up` stops every node and leaves no process behind."""
import os
import signal
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def children_of(pid: int) -> set[int]:
    """All live descendants of pid (by walking /proc)."""
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
                parents[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    found, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parents.items() if p in frontier} - found
        found |= frontier
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state != "Z"
    except OSError:
        return False


def start_graph(tmp_path):
    proc = subprocess.Popen([str(ROOT / "germ"), "up", "--log-dir", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 60
    nodes: set[int] = set()
    while time.monotonic() < deadline and len(nodes) < 2:
        time.sleep(0.5)
        nodes = {p for p in children_of(proc.pid)
                 if "node" in Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="ignore")}
    assert len(nodes) >= 2, f"nodes did not start: {nodes}"
    time.sleep(2.0)   # let them get past start-up
    return proc, nodes


def test_ctrl_c_of_germ_up_leaves_no_process(tmp_path):
    proc, nodes = start_graph(tmp_path)
    try:
        assert proc.poll() is None, proc.stdout.read()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
        assert "stopping" in out
        time.sleep(0.5)
        left = [p for p in nodes if alive(p)]
        assert not left, f"processes left behind: {left}"
    finally:
        if proc.poll() is None:
            proc.kill()


def test_sigkill_of_germ_up_still_takes_the_nodes_down(tmp_path):
    proc, nodes = start_graph(tmp_path)
    try:
        proc.kill()
        proc.wait(10)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and any(alive(p) for p in nodes):
            time.sleep(0.2)
        left = {p: Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="ignore")[:120]
                for p in nodes if alive(p)}
        assert not left, f"orphaned nodes after SIGKILL of the launcher: {left}"
    finally:
        for p in nodes:
            if alive(p):
                os.kill(p, signal.SIGKILL)
