"""Meshcat is private by default: Drake's Meshcat (which records the replay) always runs a web
server, with no authentication, so ``lbdrake run`` binds it to the loopback interface unless the
user names another with ``--meshcat-host``."""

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
    proc = subprocess.Popen([sys.executable, "-m", "lbdrake.cli", "run", str(SCENARIOS / "blind_corner.yaml"),
                             "--scenario", "condition_1", "--set", "simulation.duration_s: 1.0",
                             "--out", str(tmp_path / "run"), *args],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.PIPE, text=True)
    proc.stdin.write("\n")            # answers --meshcat's "press Enter to exit" in advance
    proc.stdin.flush()
    seen: set[str] = set()
    try:
        while proc.poll() is None:
            seen.update(_listening(proc.pid))
            time.sleep(0.2)
    finally:
        out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    return seen


def test_run_without_meshcat_listens_on_loopback_only(tmp_path):
    seen = _addresses_while_running([], tmp_path)
    assert seen, "the replay recorder's server was never seen (the probe would prove nothing)"
    assert all(a.startswith("127.0.0.1:") or a.startswith("[::1]:") for a in seen), seen
    assert (tmp_path / "run" / "replay.html").stat().st_size > 10_000


def test_live_meshcat_is_on_loopback_unless_another_host_is_named(tmp_path):
    seen = _addresses_while_running(["--meshcat"], tmp_path)
    assert seen and all(a.startswith("127.0.0.1:") or a.startswith("[::1]:") for a in seen), seen
