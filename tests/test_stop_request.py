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
