"""ros_common.StopRequest in a child process: a stop signal is only recorded, except inside an
interruptible block, which it ends at once."""
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.graph  # the child imports rclpy (ros_common)

CHILD = textwrap.dedent("""
    import os, signal, time
    from wavedriver_sim.graph.node import StopRequest

    stop = StopRequest()
    stop.install()
    os.kill(os.getpid(), signal.SIGTERM)  # outside a block: recorded, nothing raised
    print("recorded", stop.signal_name)

    fresh = StopRequest()
    fresh.install()
    t0 = time.monotonic()
    try:
        with fresh.interruptible():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(30)
        print("not interrupted")
    except KeyboardInterrupt:
        print("interrupted", fresh.signal_name, round(time.monotonic() - t0) == 0)
    try:
        with fresh.interruptible():  # a stop came before the block: it does not start
            print("block started")
    except KeyboardInterrupt:
        print("refused at its start")
    os.kill(os.getpid(), signal.SIGTERM)  # after the blocks: recorded only (the first signal is kept)
    print("after", fresh.signal_name)
""")


def test_a_stop_ends_an_interruptible_block_at_once_and_is_only_recorded_elsewhere():
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:-1] == ["recorded SIGTERM", "interrupted SIGINT True", "refused at its start",
                                          "after SIGINT"]


CONFIGURE_CHILD = textwrap.dedent("""
    from types import SimpleNamespace
    from wavedriver_sim.graph import node

    class Logger:
        def info(self, text): print("info", text)
        def error(self, text): print("error", text)

    def fake(exc):
        def configure():
            raise exc
        return SimpleNamespace(configure=configure, get_logger=Logger, _configured=False,
                               _start_diagnostics=lambda: None)

    # a stop's KeyboardInterrupt that a C++ layer re-raised as a RuntimeError: a stop, not a crash
    node.STOP.signal_name = "SIGINT"
    print("result", node.GraphNode.on_configure(fake(RuntimeError("interrupted in C++")), None))
    node.STOP.signal_name = None  # the same error without a stop request is the node's own failure
    try:
        node.GraphNode.on_configure(fake(RuntimeError("a bug")), None)
    except RuntimeError as exc:
        print("raised", exc)
""")


def test_an_error_during_configure_after_a_stop_request_is_a_stop():
    out = subprocess.run([sys.executable, "-c", CONFIGURE_CHILD], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert "info SIGINT during configure: not configured (RuntimeError: interrupted in C++)" in lines
    assert any(line.startswith("result") and "FAILURE" in line for line in lines), lines
    assert "raised a bug" in lines
