"""Meshcat is private by default: Drake's Meshcat (which records the replay) always runs a web
server, with no authentication. Recording only, ``lbdrake run`` starts it in a network namespace
of its own where the OS allows (root, or CAP_SYS_ADMIN): no socket shows on the machine at all;
elsewhere on the loopback interface. Live (``--meshcat``) it binds the loopback interface unless
the user names another with ``--meshcat-host``."""

import subprocess
import sys
import time
from pathlib import Path

from conftest import SCENARIOS

REPO = Path(__file__).resolve().parents[2]


def _listening(pid: int) -> list[str]:
    """Local addresses of the TCP sockets process ``pid`` listens on (``ss -ltnp``)."""
    out = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True, check=True).stdout
    return [line.split()[3] for line in out.splitlines() if f"pid={pid}," in line]


def _addresses_while_running(args, tmp_path) -> set[str]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "lbdrake.cli",
            "run",
            str(SCENARIOS / "blind_corner.yaml"),
            "--scenario",
            "condition_1",
            "--set",
            "simulation.duration_s: 1.0",
            "--out",
            str(tmp_path / "run"),
            *args,
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.PIPE,
        text=True,
    )
    proc.stdin.write("\n")  # answers --meshcat's "press Enter to exit" in advance
    proc.stdin.flush()
    seen: set[str] = set()
    try:
        while proc.poll() is None:
            seen.update(_listening(proc.pid))
            time.sleep(0.2)
    finally:
        out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    _addresses_while_running.output = out + err
    return seen


def _may_create_network_namespaces() -> bool:
    """Whether this process may unshare its network namespace (what the recorder needs)."""
    try:
        return subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode == 0
    except FileNotFoundError:
        return False


def test_the_private_network_holds_the_threads_it_starts_and_gives_the_caller_back():
    import os
    import threading

    from lbdrake.cli import _in_private_network

    own = os.readlink("/proc/thread-self/ns/net")
    seen = {}

    def make():
        def record():
            seen["thread"] = os.readlink("/proc/thread-self/ns/net")

        worker = threading.Thread(target=record)
        worker.start()
        worker.join()
        return "made"

    result = _in_private_network(make)
    assert os.readlink("/proc/thread-self/ns/net") == own  # the caller is back
    if _may_create_network_namespaces():
        assert result == "made" and seen["thread"] != own  # its thread stayed out
    else:
        assert result is None and not seen  # refused: make never ran


def test_run_without_meshcat_shows_no_listening_socket(tmp_path):
    seen = _addresses_while_running([], tmp_path)
    if _may_create_network_namespaces():
        assert seen == set(), seen  # the recorder's server lives in a namespace of its own
    else:
        assert all(a.startswith("127.0.0.1:") or a.startswith("[::1]:") for a in seen), seen
    assert (tmp_path / "run" / "replay.html").stat().st_size > 10_000
    # Nor does it name a server URL nobody needs (the recorder's).
    assert "Meshcat listening" not in _addresses_while_running.output


def test_live_meshcat_is_on_loopback_unless_another_host_is_named(tmp_path):
    # (Also the probe's own check: a live server is seen, so an empty set above means none.)
    seen = _addresses_while_running(["--meshcat"], tmp_path)
    assert seen and all(a.startswith("127.0.0.1:") or a.startswith("[::1]:") for a in seen), seen
