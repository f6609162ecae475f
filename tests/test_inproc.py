"""The composed mode's in-process bus (graph/inproc.py), with stand-ins for rclpy's publisher and timer."""
from __future__ import annotations

import pytest

from wavedriver_sim.graph import inproc

pytestmark = pytest.mark.unit


class FakeTimer:
    def __init__(self):
        self.armed = False

    def cancel(self):
        self.armed = False

    def reset(self):
        self.armed = True


class FakeNode:
    def __init__(self):
        self.timer = FakeTimer()

    def create_timer(self, _period, callback, clock=None):
        self.callback = callback
        return self.timer


class FakePublisher:
    def __init__(self, topic: str, outside_readers: int = 0):
        self.topic_name, self.is_activated, self.outside = topic, False, outside_readers
        self.sent: list[bytes] = []

    def get_subscription_count(self) -> int:
        return self.outside

    def publish(self, data: bytes) -> None:
        self.sent.append(data)


def _bus():
    bus = inproc.InProcessBus(["a", "b"], clock_producers=["a"])
    node = FakeNode()
    bus.attach(node)
    return bus, node


def test_locality_follows_the_producers():
    bus, _ = _bus()
    assert bus.clock_local and bus.is_local(["a"]) and bus.is_local(["a", "b"])
    assert not bus.is_local(["a", "external"]) and not bus.is_local([])


def test_deliveries_wait_for_the_executor_and_keep_publication_order():
    bus, node = _bus()
    got = []
    pub = inproc.LocalPublisher(bus, FakePublisher("/x"), durable=False)
    bus.subscribe("/x", lambda d: (got.append(d), d == b"1" and pub.publish(b"3")))
    queue = bus.queue("/x")
    pub.publish(b"0")  # not activated yet: nothing goes anywhere, as rclpy's lifecycle publisher
    pub.dds.is_activated = True
    pub.publish(b"1")
    pub.publish(b"2")
    assert got == [] and node.timer.armed  # never inside publish(): from the executor's timer
    node.callback()
    assert got == [b"1", b"2", b"3"] and not node.timer.armed
    assert queue.take_all() == [b"1", b"2", b"3"] and queue.take() is None
    assert pub.dds.sent == []  # no reader outside the process: nothing on DDS


def test_dds_carries_what_readers_outside_the_process_and_late_joiners_need():
    bus, node = _bus()
    outside = inproc.LocalPublisher(bus, FakePublisher("/y", outside_readers=1), durable=False)
    latched = inproc.LocalPublisher(bus, FakePublisher("/status"), durable=True)
    for p in (outside, latched):
        p.dds.is_activated = True
        p.publish(b"m")
    assert outside.dds.sent == [b"m"] and latched.dds.sent == [b"m"]
    late = bus.queue("/status")  # a late local reader gets the newest latched sample
    assert late.take() == b"m" and bus.queue("/y").take() is None


def test_a_long_chain_yields_to_the_executor_within_the_budget(monkeypatch):
    bus, node = _bus()
    pub = inproc.LocalPublisher(bus, FakePublisher("/z"), durable=False)
    pub.dds.is_activated = True
    now = [0.0]
    monkeypatch.setattr(inproc.time, "monotonic", lambda: now[0])
    count = []

    def step(_data):  # each delivery takes 1 ms and publishes the next: a lockstep chain
        count.append(1)
        now[0] += 1e-3
        pub.publish(b"n")

    bus.subscribe("/z", step)
    pub.publish(b"n")
    node.callback()
    first = len(count)
    assert 0 < first <= round(inproc.BUDGET_S / 1e-3) + 1 and node.timer.armed  # the rest waits for the next turn
    node.callback()
    assert len(count) >= 2 * first - 1


def test_latest_queue_keeps_the_newest_sample_only():
    bus, _ = _bus()
    clock = bus.queue("/clock", latest=True)
    for data in (b"1", b"2", b"3"):
        bus.deliver("/clock", data)
    assert clock.take() == b"3" and clock.take() is None


def test_a_reader_matched_outside_gets_the_samples_from_the_next_look_on(monkeypatch):
    bus, _ = _bus()
    now = [0.0]
    monkeypatch.setattr(inproc.time, "monotonic", lambda: now[0])
    pub = inproc.LocalPublisher(bus, FakePublisher("/w"), durable=False)
    pub.dds.is_activated = True
    pub.publish(b"0")
    pub.dds.outside = 1  # a probe matches
    now[0] += inproc.MATCHED_RECHECK_S / 2
    pub.publish(b"1")  # within the recheck interval: the writer was not asked again
    now[0] += inproc.MATCHED_RECHECK_S
    pub.publish(b"2")
    pub.dds.outside = 0  # the probe leaves
    now[0] += 2 * inproc.MATCHED_RECHECK_S
    pub.publish(b"3")
    assert pub.dds.sent == [b"2"]


def test_a_decoding_subscriber_gets_a_read_only_copy_of_the_published_message():
    import numpy as np

    from wavedriver_sim.graph import messages

    bus, node = _bus()
    pub = inproc.LocalPublisher(bus, FakePublisher("/m"), durable=False)
    pub.dds.is_activated = True
    raw, decoded = [], []
    bus.subscribe("/m", raw.append)
    bus.subscribe("/m", lambda data: pytest.fail("decoded bytes although the message was given"), decoded.append)
    coefficients = np.arange(4.0)
    msg = messages.message("wavedriver_msgs/msg/ModalCoefficients")(
        header=messages.header(10_000_000, "pupil"), frame=3, basis="b", first_mode=0, coefficients=coefficients)
    pub.send(msg)
    coefficients[:] = -1.0  # the publisher goes on with its own array
    node.callback()
    (got,) = decoded
    reference = messages.decode(raw[0], "wavedriver_msgs/msg/ModalCoefficients")
    np.testing.assert_array_equal(got.coefficients, reference.coefficients)
    assert np.array_equal(reference.coefficients, np.arange(4.0)) and not got.coefficients.flags.writeable
    assert (got.frame, got.basis, got.header.stamp.nanosec) == (reference.frame, reference.basis, 10_000_000)


def test_an_endpoint_removed_no_longer_asks_for_bytes_or_copies(monkeypatch):
    import numpy as np

    from wavedriver_sim.graph import messages

    encoded, copies = [], []
    monkeypatch.setattr(inproc, "encode", lambda msg: encoded.append(msg) or messages.encode(msg))
    monkeypatch.setattr(inproc, "frozen", lambda msg: copies.append(msg) or messages.frozen(msg))
    bus, _ = _bus()
    pub = inproc.LocalPublisher(bus, FakePublisher("/m"), durable=False)
    pub.dds.is_activated = True
    msg = messages.message("wavedriver_msgs/msg/ModalCoefficients")(
        header=messages.header(10_000_000, "pupil"), frame=3, basis="b", first_mode=0, coefficients=np.arange(4.0))
    reader, recorder = bus.queue("/m"), bus.queue("/m", messages=True)
    pub.send(msg)
    assert len(encoded) == len(copies) == 1
    reader.destroy()
    recorder.destroy()
    pub.send(msg)
    assert len(encoded) == len(copies) == 1  # nobody left to take either


def test_a_sent_message_is_encoded_only_for_the_endpoints_that_take_bytes(monkeypatch):
    import numpy as np

    from wavedriver_sim.graph import messages

    encoded = []
    monkeypatch.setattr(inproc, "encode", lambda msg: encoded.append(msg) or messages.encode(msg))
    now = [0.0]
    monkeypatch.setattr(inproc.time, "monotonic", lambda: now[0])
    bus, node = _bus()
    pub = inproc.LocalPublisher(bus, FakePublisher("/m"), durable=False)
    pub.dds.is_activated = True
    decoded = []
    bus.subscribe("/m", lambda data: pytest.fail("bytes to a decoding subscriber"), decoded.append)
    msg = messages.message("wavedriver_msgs/msg/ModalCoefficients")(
        header=messages.header(10_000_000, "pupil"), frame=3, basis="b", first_mode=0, coefficients=np.arange(4.0))
    pub.send(msg)
    assert encoded == [] and pub.dds.sent == []  # nobody took the bytes: none were made
    recorder = bus.queue("/m", messages=True)  # the recorder's queue holds the message, a read-only copy
    pub.send(msg)
    (held,) = recorder.take_all()
    assert encoded == [] and held is not msg and not held.coefficients.flags.writeable
    assert messages.encode(held) == messages.encode(msg)
    recorder.destroy()
    reader = bus.queue("/m")  # a polled reader of bytes gets them
    pub.send(msg)
    assert encoded == [msg] and reader.take_all() == [messages.encode(msg)]
    reader.destroy()
    pub.dds.outside = 1  # a reader outside the process: DDS gets the bytes from the next look on
    now[0] += inproc.MATCHED_RECHECK_S
    pub.send(msg)
    assert len(encoded) == 2 and pub.dds.sent == [messages.encode(msg)]
    node.callback()
    assert len(decoded) == 4
    latched = inproc.LocalPublisher(bus, FakePublisher("/latched"), durable=True)
    latched.dds.is_activated = True
    latched.send(msg)  # a durable topic keeps its bytes for late joiners, with or without readers
    assert len(encoded) == 3 and bus.latched["/latched"] == messages.encode(msg) == latched.dds.sent[0]
