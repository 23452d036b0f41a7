"""The launcher's reaper: a node that ignores SIGTERM does not outlive a SIGKILLed launcher."""
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

STUBBORN_NODE = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(600)"


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def launcher(*, exit_node_after_s: float | None = None) -> tuple[subprocess.Popen, int, int]:
    """A stand-in launcher process: one Graph child that ignores SIGTERM, and its reaper."""
    script = textwrap.dedent(f"""
        import subprocess, sys, time
        from germ_policy.launcher import Graph
        node = subprocess.Popen([sys.executable, "-c", {STUBBORN_NODE!r}], start_new_session=True)
        graph = Graph([])
        graph.procs = [(None, node)]
        graph._start_reaper()
        print(node.pid, flush=True)
        if {exit_node_after_s!r} is not None:
            time.sleep({exit_node_after_s!r}); node.kill(); node.wait()
        time.sleep(600)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    node = int(proc.stdout.readline())
    reapers = [int(d.name) for d in Path("/proc").iterdir() if d.name.isdigit() and alive(int(d.name))
               and f"--reap {proc.pid} ".encode() in (d / "cmdline").read_bytes().replace(b"\0", b" ") + b" "]
    assert len(reapers) == 1, f"expected one reaper for launcher {proc.pid}, found {reapers}"
    return proc, node, reapers[0]


def wait_gone(pid: int, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and alive(pid):
        time.sleep(0.1)
    return not alive(pid)


def test_reaper_kills_a_node_that_ignores_sigterm_once_the_launcher_is_killed():
    proc, node, reaper = launcher()
    try:
        time.sleep(1.0)
        assert alive(node) and alive(reaper), "the reaper must leave the graph alone while the launcher lives"
        proc.kill()
        proc.wait(10)
        assert wait_gone(node, 12), "a node that ignores SIGTERM outlived the SIGKILLed launcher"
        assert wait_gone(reaper, 5), "the reaper did not exit after its work"
    finally:
        for pid in (node, reaper):
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()


def test_reaper_exits_by_itself_when_the_graph_stopped():
    proc, node, reaper = launcher(exit_node_after_s=0.5)
    try:
        assert wait_gone(reaper, 10), "the reaper outlived the graph it watches"
        assert proc.poll() is None
    finally:
        for pid in (node, reaper):
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
        proc.kill()
