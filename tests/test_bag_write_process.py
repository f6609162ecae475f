"""The bag writer in a child process: the inline writer's bytes, its errors, and a complete bag when the
recorder's process is killed (read back with the official mcap reader)."""
from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import textwrap
import time

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("wavedriver_msgs.msg")

from mcap.reader import make_reader
from rclpy.serialization import serialize_message

from conftest import write_bag
from test_bag_writer import DATA_QOS, QOS, TYPES, _mcap, _messages
from wavedriver_sim.bag import write_process
from wavedriver_sim.bag.write import BagWriteError
from wavedriver_sim.bag.write_process import BagWriterProcess

pytestmark = pytest.mark.graph


def _cdr(n: int):
    return [(topic, t, serialize_message(msg)) for topic, t, msg in _messages(n)]


def _bag(path, messages, **kwargs):
    return write_bag(path, TYPES, messages, qos={topic: QOS.get(topic, DATA_QOS) for topic in TYPES},
                     custom={"wavedriver_scenario": "{}"}, chunk_size=8192, **kwargs)


def test_the_child_writes_the_inline_writers_bytes(tmp_path):
    messages = _cdr(400)
    inline, child = tmp_path / "inline" / "run", tmp_path / "child" / "run"  # one bag name: it is in the metadata
    _bag(inline, messages)
    _bag(child, messages, writer=BagWriterProcess, flush_every=37)
    assert _mcap(child).read_bytes() == _mcap(inline).read_bytes()
    assert (child / "metadata.yaml").read_text() == (inline / "metadata.yaml").read_text()


def test_a_child_started_ahead_writes_the_same_bag_and_an_unused_one_ends(tmp_path):
    import functools

    messages = _cdr(50)
    inline, early = tmp_path / "inline" / "run", tmp_path / "early" / "run"
    _bag(inline, messages)
    child = write_process.spawn()
    _bag(early, messages, writer=functools.partial(BagWriterProcess, child=child), flush_every=7)
    assert child.returncode == 0  # the writer took it, and it ended with the bag
    assert _mcap(early).read_bytes() == _mcap(inline).read_bytes()
    unused = BagWriterProcess(tmp_path / "never", child=write_process.spawn())
    spare = unused._spare
    unused.close()  # never opened: the child is ended, no bag made
    assert spare.returncode == 0 and not (tmp_path / "never").exists()


def test_the_childs_errors_keep_their_words(tmp_path):
    (tmp_path / "there").mkdir()
    with pytest.raises(BagWriteError, match="exists already"):
        BagWriterProcess(tmp_path / "there").open()
    with pytest.raises(BagWriteError, match="lz4"):  # refused before any child starts
        BagWriterProcess(tmp_path / "a", compression="lz4")
    with pytest.raises(BagWriteError, match="chunk_size 512 B is below 1024 B"):
        BagWriterProcess(tmp_path / "a", chunk_size=512)
    with BagWriterProcess(tmp_path / "b") as w, pytest.raises(BagWriteError, match="nope_msgs/msg/Missing"):
        w.add_connection("/x", "nope_msgs/msg/Missing")
    with BagWriterProcess(tmp_path / "c") as w, pytest.raises(BagWriteError, match="/x added twice"):
        w.add_connection("/x", "std_msgs/msg/Header")
        w.add_connection("/x", "std_msgs/msg/Header")
    (tmp_path / "file").write_text("")
    w = BagWriterProcess(tmp_path / "file" / "bag")
    w.open()  # the child finds it cannot create the bag: the next sync says so, in the inline writer's words
    assert select.select([w._child.stdout], [], [], 30)[0]  # it has answered the open
    time.sleep(0.3)
    assert w._child.poll() is None  # and waits for the sync, so what is sent meanwhile is not a broken pipe
    w.add_connection("/x", "std_msgs/msg/Header")
    with pytest.raises(BagWriteError, match=r"cannot create bag .*file/bag: Not a directory"):
        w.sync()
    assert w._child.returncode == 0  # the child has ended
    w.close()  # and the writer is closed


def test_the_childs_death_is_reported_at_the_next_flush(tmp_path):
    w = BagWriterProcess(tmp_path / "bag")
    w.open()
    conn = w.add_connection("/telescope/residual", TYPES["/telescope/residual"])
    os.kill(w._child.pid, signal.SIGKILL)
    w._child.wait()
    w.write(conn, 1, b"\0\1\0\0" + bytes(60))
    with pytest.raises(BagWriteError, match=r"writer process exited with code -9; messages after"):
        w.flush()
    w.close()  # idempotent after the failure


def test_a_killed_recorder_process_leaves_a_complete_bag(tmp_path):
    """The recorder's process dies (SIGKILL) after a flush: the child finishes the bag with everything sent."""
    script = textwrap.dedent(f"""
        import os, signal, sys
        sys.path[:0] = {[str(p) for p in (os.path.dirname(__file__),)]!r}
        from test_bag_write_process import _cdr, TYPES
        from wavedriver_sim.bag.write_process import BagWriterProcess
        w = BagWriterProcess({str(tmp_path / "bag")!r}, chunk_size=8192)
        w.open()
        conns = {{topic: w.add_connection(topic, msgtype) for topic, msgtype in TYPES.items()}}
        for topic, t, data in _cdr(200):
            w.write(conns[topic], t, data)
        w.flush()
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert run.returncode == -signal.SIGKILL, run.stderr
    deadline = time.monotonic() + 30
    while not (tmp_path / "bag" / "metadata.yaml").exists():  # the child sees its pipe close and finishes the bag
        assert time.monotonic() < deadline, "the writer process did not finish the bag"
        time.sleep(0.05)
    with _mcap(tmp_path / "bag").open("rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # finished: summary and footer written
        assert sum(1 for _ in reader.iter_messages()) == len(_cdr(200))
