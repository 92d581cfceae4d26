"""The process supervisor against real child processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

import pytest

from groundstation.launcher import LaunchError, ProcessSpec, Supervisor, make_run_dir
from tests.launcher.proctools import pid_gone, tcp_port_free, thread_nice_values, wait_until


def py(name: str, code: str, ready: str | None = None) -> ProcessSpec:
    return ProcessSpec(name, (sys.executable, "-c", textwrap.dedent(code)), ready)


def test_run_dirs_are_unique(tmp_path):
    first = make_run_dir(tmp_path, "demo")
    second = make_run_dir(tmp_path, "demo")
    assert first != second and first.is_dir() and second.is_dir()
    assert first.name.endswith("-demo")


def test_waits_for_ready_lines_and_logs_each_process(tmp_path):
    with Supervisor(tmp_path) as sup:
        children = sup.start_all([
            py("slow", """
                import time
                print("booting"); time.sleep(0.5); print("READY at 1"); time.sleep(60)
            """, ready=r"READY at \d"),
            py("fast", "import time; print('up'); time.sleep(60)", ready="^up"),
        ], ready_timeout_s=30)
        assert all(c.ready.is_set() and c.alive() for c in children)
        manifest = json.loads((tmp_path / "processes.json").read_text())
        assert [row["name"] for row in manifest] == ["slow", "fast"]
        assert [row["pid"] for row in manifest] == [c.pid for c in children]
    log = (tmp_path / "logs" / "slow.log").read_text()
    assert "booting" in log and "READY at 1" in log
    assert all(pid_gone(c.pid) for c in children)


def test_early_exit_is_reported_with_the_log_tail(tmp_path):
    with Supervisor(tmp_path) as sup:
        sup.start(py("broken", "import sys; print('bad config: x'); sys.exit(3)", ready="READY"))
        with pytest.raises(LaunchError, match=r"(?s)broken exited with code 3.*bad config: x"):
            sup.wait_ready(sup.children, timeout_s=30)


def test_ready_timeout_names_the_process_and_pattern(tmp_path):
    with Supervisor(tmp_path) as sup:
        child = sup.start(py("silent", "import time; time.sleep(60)", ready="READY"))
        with pytest.raises(LaunchError, match=r"silent not ready after 1 s.*'READY'"):
            sup.wait_ready([child], timeout_s=1)
    assert pid_gone(child.pid)


def test_stop_terminates_then_kills_and_frees_ports(tmp_path):
    # one child exits cleanly on SIGTERM; one ignores it and holds a TCP listener and a
    # grandchild in its process group: all must be gone after stop(), port included.
    with Supervisor(tmp_path, grace_s=1.0) as sup:
        polite = sup.start(py("polite", """
            import signal, sys, time
            signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
            print("ready", flush=True); time.sleep(60)
        """, ready="ready"))
        stubborn = sup.start(py("stubborn", """
            import signal, socket, subprocess, sys, time
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            s = socket.socket(); s.bind(("127.0.0.1", 0)); s.listen()
            g = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
            print("ready", s.getsockname()[1], g.pid, flush=True); time.sleep(60)
        """, ready="ready"))
        sup.wait_ready(sup.children, timeout_s=30)
        _, port, grandchild = stubborn.tail().split()
        port, grandchild = int(port), int(grandchild)
        assert not tcp_port_free(port)
        codes = sup.stop()
    assert codes == {"polite": 0, "stubborn": -signal.SIGKILL}
    assert pid_gone(polite.pid) and pid_gone(stubborn.pid)
    assert wait_until(lambda: pid_gone(grandchild), timeout_s=10)
    assert tcp_port_free(port)


def test_children_die_with_a_killed_launcher(tmp_path):
    # the launcher itself is SIGKILLed (no chance to clean up): PR_SET_PDEATHSIG stops children
    launcher = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from groundstation.launcher import ProcessSpec, Supervisor
        sup = Supervisor({str(tmp_path)!r})
        c = sup.start(ProcessSpec("sleeper", (sys.executable, "-c",
                      "import time; print('ready', flush=True); time.sleep(60)"), "ready"))
        sup.wait_ready([c], 30)
        print(c.pid, flush=True)
        time.sleep(60)
    """)], stdout=subprocess.PIPE, text=True, cwd=os.getcwd())
    try:
        child_pid = int(launcher.stdout.readline())
        assert not pid_gone(child_pid)
        launcher.send_signal(signal.SIGKILL)
        launcher.wait(10)
        assert wait_until(lambda: pid_gone(child_pid), timeout_s=10)
    finally:
        launcher.kill()
        launcher.wait()
        launcher.stdout.close()


def test_restart_replaces_a_child(tmp_path):
    with Supervisor(tmp_path) as sup:
        first = sup.start(py("agent-1", "import time; print('ready'); time.sleep(60)", "ready"))
        sup.wait_ready([first], 30)
        second = sup.restart(first)
        sup.wait_ready([second], 30)
        assert pid_gone(first.pid) and second.alive() and second.pid != first.pid
        assert [c.name for c in sup.children] == ["agent-1"]
    assert (tmp_path / "logs" / "agent-1.log").read_text().count("ready") == 2


def test_a_niced_child_runs_every_thread_at_its_nice_value(tmp_path):
    own = os.nice(0)
    with Supervisor(tmp_path) as sup:
        niced = sup.start(ProcessSpec("observer", py("", """
            import threading, time
            threading.Thread(target=time.sleep, args=(60,), daemon=True).start()
            print("ready", threading.active_count(), flush=True); time.sleep(60)
        """).argv, "ready", nice=5))
        plain = sup.start(py("agent", "import time; print('ready', flush=True); time.sleep(60)", "ready"))
        sup.wait_ready(sup.children, timeout_s=30)
        assert niced.tail().split() == ["ready", "2"]
        assert thread_nice_values(niced.pid) == {min(own + 5, 19)}
        assert thread_nice_values(plain.pid) == {own}
