"""exit_deadline: a teardown that blocks while holding the GIL still ends, with the status asked for."""
from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

pytestmark = pytest.mark.unit

CHILD = textwrap.dedent("""
    import ctypes, signal, sys, time
    from wavedriver_sim.graph.exit_deadline import exit_deadline
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(99))  # a Python handler cannot run while the GIL is held
    print("ready", flush=True)
    if sys.argv[1] == "blocks":
        with exit_deadline(0.2, 7):
            ctypes.PyDLL(None).pause()  # libc pause() called without releasing the GIL: blocks for ever
    else:
        with exit_deadline(0.2, 7):
            pass
        time.sleep(0.6)  # three deadlines: a disarmed timer must not fire
        sys.exit(3)
""")


def _run(mode: str, timeout_s: float = 20.0) -> tuple[int, float]:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", CHILD, mode], capture_output=True, text=True, timeout=timeout_s)
    assert proc.stdout.startswith("ready"), proc.stderr
    return proc.returncode, time.monotonic() - t0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX timers with SIGEV_THREAD: Linux/glibc")
def test_a_block_stuck_holding_the_gil_exits_with_the_status_at_the_deadline():
    code, wall = _run("blocks")
    assert code == 7
    assert wall < 15.0


def test_a_block_that_finishes_disarms_the_deadline():
    code, _ = _run("finishes")
    assert code == 3
