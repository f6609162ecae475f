"""The bag player without ROS: the window of --start-offset / --playback-duration, --loop, and the playback
controls (pause, seek, speed) from another thread, as the Foxglove server calls them."""
from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import pytest

from wavedriver_sim.bag.play import ENDED, PAUSED, PLAYING, Player
from wavedriver_sim.errors import InputError

pytestmark = pytest.mark.unit

FRAME_NS = 10_000_000


class FakeBag:
    """Frames k = 0..n-1 of one topic at (k + 1) frames, with BagReader's messages(topics, start_ns, end_ns)."""

    def __init__(self, n: int):
        self.n, self.start_ns, self.end_ns = n, FRAME_NS, n * FRAME_NS

    def messages(self, topics, start_ns=None, end_ns=None):
        for k in range(self.n):
            t = (k + 1) * FRAME_NS
            if (start_ns is None or t >= start_ns) and (end_ns is None or t <= end_ns):
                yield "/x", "t/msg/T", t, k.to_bytes(4, "little")


TRACKS = [SimpleNamespace(topic=SimpleNamespace(name="/x"))]


def _frames(got):
    return [int.from_bytes(d, "little") for _, _, d in got]


def test_start_offset_and_playback_duration_select_a_window_of_bag_time():
    player = Player(FakeBag(100), TRACKS, 0.0, start_offset_s=0.2, duration_s=0.3)
    got, states = [], []
    assert player.run(lambda *m: got.append(m), on_state=states.append) == 31
    assert _frames(got) == list(range(20, 51))  # stamps 0.21 .. 0.51 s: [first + 0.2, first + 0.5]
    assert player.time_range == (FRAME_NS + 200_000_000, FRAME_NS + 500_000_000)
    assert [s.status for s in states] == [ENDED] and states[0].time_ns == player.end_ns


def test_loop_starts_again_at_the_window_start_until_stopped():
    player = Player(FakeBag(10), TRACKS, 0.0, start_offset_s=0.05, loop=True)
    got, jumps = [], []

    def emit(*m):
        got.append(m)
        if len(got) == 12:
            player.stop()

    player.run(emit, on_jump=jumps.append)
    assert _frames(got) == [5, 6, 7, 8, 9] * 2 + [5, 6]
    assert jumps == [6 * FRAME_NS, 6 * FRAME_NS] and player.loops == 2


def test_pause_seek_and_resume_from_another_thread():
    player = Player(FakeBag(400), TRACKS, 1.0)  # 4 s of bag time at real time
    got, jumps = [], []
    done = threading.Event()

    def control():
        while len(got) < 5:
            time.sleep(0.005)
        paused = player.request(play=False)
        assert paused.status == PAUSED and not paused.did_seek
        time.sleep(0.2)
        n = len(got)
        seek = player.request(play=False, seek_ns=300 * FRAME_NS)  # frame 299's stamp
        assert seek.did_seek and seek.time_ns == 300 * FRAME_NS and seek.status == PAUSED
        time.sleep(0.1)
        assert len(got) == n  # nothing while paused
        got.append(("resume", 0, b""))
        assert player.request(play=True, speed=2.0).status == PLAYING
        while len(got) < n + 11:
            time.sleep(0.005)
        player.stop()
        done.set()

    thread = threading.Thread(target=control)
    thread.start()
    player.run(lambda *m: got.append(m), on_jump=jumps.append)
    thread.join(10)
    assert done.is_set()
    resumed = [m for m in got[got.index(("resume", 0, b"")) + 1:]]
    assert _frames(resumed)[:10] == list(range(299, 309))  # from the seek time on, in order
    assert jumps == [300 * FRAME_NS] and player.pacer.rate == 2.0
    assert _frames(got[:5]) == [0, 1, 2, 3, 4]


def test_a_seek_is_clamped_to_the_window_and_the_end_is_reported():
    player = Player(FakeBag(50), TRACKS, 0.0, start_offset_s=0.1)
    assert player.request(seek_ns=0).time_ns == player.start_ns
    assert player.request(seek_ns=10**12).time_ns == player.end_ns
    assert player.state().status == PLAYING


@pytest.mark.parametrize("kwargs, message", [
    ({"start_offset_s": -1.0}, "--start-offset -1 s must be >= 0"),
    ({"start_offset_s": 2.0}, "--start-offset 2 s is past the end of the bag (0.49 s of bag time)"),
    ({"duration_s": 0.0}, "--playback-duration 0 s must be > 0"),
])
def test_a_bad_window_is_refused_naming_it(kwargs, message):
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        Player(FakeBag(50), TRACKS, 1.0, **kwargs)
