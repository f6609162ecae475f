"""The Jazzy-layout bag writer, checked with readers nobody here wrote: the official ``mcap`` +
``mcap-ros2-support`` decoders, rosbags' Reader, rclpy's own type hashes and the installed .msg files."""
from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np
import pytest

from conftest import fresh_ros_env, write_bag

pytest.importorskip("rclpy")
pytest.importorskip("wavedriver_msgs.msg")

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader

from wavedriver_sim.bag.write import BagWriteError, BagWriter
from wavedriver_sim.graph.messages import typestore

pytestmark = pytest.mark.graph

DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
TYPES = {
    "/telescope/residual": "wavedriver_msgs/msg/ModalCoefficients",
    "/lgs_wfs/measurement": "wavedriver_msgs/msg/WfsMeasurement",
    "/lgs/state": "wavedriver_msgs/msg/LgsState",
    "/scenario": "wavedriver_msgs/msg/Scenario",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/lgs_wfs/image": "sensor_msgs/msg/Image",
}
QOS = {"/scenario": LATCHED_QOS, "/clock": CLOCK_QOS}
FRAME_NS = 10_000_000  # 100 Hz


def _class(msgtype: str):
    import importlib
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _stamp(msg, t_ns: int) -> None:
    stamp = msg.header.stamp if hasattr(msg, "header") else msg.clock
    stamp.sec, stamp.nanosec = divmod(t_ns, 1_000_000_000)


def _messages(n: int, n_modes: int = 40, seed: int = 1):
    """(topic, t_ns, message) of n frames: residual, measurement and clock every frame, LGS state
    every 2nd, an image every 10th, the scenario once (at t = 0)."""
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image
    from wavedriver_msgs.msg import LgsState, ModalCoefficients, Scenario, WfsMeasurement

    rng = np.random.default_rng(seed)
    out = [("/scenario", 0, Scenario(name="test", parameters_json='{"seed": 1, "units": "m rms"}'))]
    for k in range(n):
        t = (k + 1) * FRAME_NS
        res = rng.standard_normal(n_modes) * 1e-11
        m = ModalCoefficients(frame=k, basis="eac1_segment_ptt", first_mode=0, coefficients=res.tolist())
        m.header.frame_id = "pupil"
        w = WfsMeasurement(sensor_id="lgs_wfs", wfs_type="zwfs", frame=k, basis="eac1_segment_ptt",
                           coefficients=(res + rng.standard_normal(n_modes) * 1e-12).tolist(),
                           noiseless_coefficients=res.tolist(), photons_per_frame=1e6, exposure_time=0.01,
                           photon_noise=True)
        c = Clock()
        for msg in (m, w, c):
            _stamp(msg, t)
        out += [("/telescope/residual", t, m), ("/lgs_wfs/measurement", t, w), ("/clock", t, c)]
        if k % 2 == 0:
            s = LgsState(frame=k // 2, range=4.0e7, photon_flux=1e9, apparent_magnitude=-3.0,
                         tip_tilt_focus=[1e-12, -2e-12, 3e-12])
            s.position.x, s.velocity.z = 0.5, -1e-3
            _stamp(s, t)
            out.append(("/lgs/state", t, s))
        if k % 10 == 0:
            img = Image(height=4, width=4, encoding="32FC1", is_bigendian=0, step=16,
                        data=rng.random(16).astype(np.float32).tobytes())
            _stamp(img, t)
            out.append(("/lgs_wfs/image", t, img))
    return out


def _write(path: Path, messages, **kwargs) -> BagWriter:
    first = messages[0][2]
    scenario = first if isinstance(first, str) else getattr(first, "parameters_json", "")
    return write_bag(path, TYPES, [(topic, t, msg if isinstance(msg, bytes) else serialize_message(msg))
                                   for topic, t, msg in messages],
                     qos={topic: QOS.get(topic, DATA_QOS) for topic in TYPES},
                     custom={"wavedriver_scenario": scenario}, **kwargs)


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    messages = _messages(300)
    path = tmp_path_factory.mktemp("bags") / "run"
    _write(path, messages)
    return path, messages


def _mcap(path: Path) -> Path:
    (only,) = path.glob("*.mcap")
    return only


def _fields(msg) -> dict:
    """A plain dict of a message's fields (rclpy message, or mcap_ros2's decoded object)."""
    names = msg.get_fields_and_field_types() if hasattr(msg, "get_fields_and_field_types") else msg.__slots__
    out = {}
    for name in names:
        name = name.lstrip("_")
        value = getattr(msg, name)
        if hasattr(value, "__slots__") and not isinstance(value, (str, bytes)):
            value = _fields(value)
        elif isinstance(value, (bytes, bytearray, memoryview)) or (hasattr(value, "tobytes") and name == "data"):
            value = bytes(value)
        elif not isinstance(value, (str, int, float, bool)):
            value = list(value)
        out[name] = value
    return out


def test_official_mcap_reader_decodes_every_message(bag):
    path, messages = bag
    with _mcap(path).open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2"
        decoded = [(channel.topic, msg.log_time, msg.publish_time, ros)
                   for _, channel, msg, ros in reader.iter_decoded_messages(log_time_order=True)]
    assert len(decoded) == len(messages)
    want = {(topic, t): _fields(m) for topic, t, m in messages}
    got = {(topic, t): _fields(m) for topic, t, _, m in decoded}
    assert got == want
    assert [t for _, t, _, _ in decoded] == sorted(t for _, t, _ in messages)
    assert all(t == p for _, t, p, _ in decoded)  # log time = publish time


def test_rosbags_reader_reads_it(bag):
    path, messages = bag
    store = typestore()
    with Reader(path) as reader:
        assert reader.ros_distro == "jazzy"
        assert reader.message_count == len(messages)
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {t: sum(1 for m in messages if m[0] == t) for t in TYPES}
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
        assert qos["/telescope/residual"].depth == 1000
        assert qos["/telescope/residual"].durability.name == "TRANSIENT_LOCAL"
        assert qos["/clock"].durability.name == "VOLATILE"
        res = [c for c in reader.connections if c.topic == "/telescope/residual"]
        frames = [store.deserialize_cdr(d, c.msgtype).frame for c, _, d in reader.messages(connections=res)]
        assert frames == list(range(300))
        assert reader.storage.metadata.custom["wavedriver_scenario"] == messages[0][2].parameters_json


def test_metadata_span_covers_every_channel_and_jazzy_fields(bag):
    path, _ = bag
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["ros_distro"] == "jazzy" and info["storage_identifier"] == "mcap"
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    start = info["starting_time"]["nanoseconds_since_epoch"]
    end = start + info["duration"]["nanoseconds"]
    assert info["duration"]["nanoseconds"] == 300 * FRAME_NS  # scenario at 0, last frame at 300 frames
    with _mcap(path).open("rb") as f:
        times: dict[str, list[int]] = {}
        for _, channel, msg in make_reader(f).iter_messages():
            times.setdefault(channel.topic, []).append(msg.log_time)
    assert set(times) == set(TYPES)
    for topic, ts in times.items():
        assert start <= min(ts) and max(ts) <= end, topic
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert topics["/lgs/state"]["message_count"] == 150
    q = topics["/scenario"]["topic_metadata"]["offered_qos_profiles"][0]
    assert q["history"] == "keep_last" and q["depth"] == 50 and q["reliability"] == "reliable"
    assert q["durability"] == "transient_local" and set(q["deadline"]) == {"sec", "nsec"}


def _rclpy_type_hashes(types: dict[str, str]) -> dict[str, str]:
    """The RIHS01 hash rclpy reports for each topic's type (a publisher per topic, its endpoint info)."""
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(fresh_ros_env()["ROS_DOMAIN_ID"]))
    try:
        node = rclpy.create_node("type_hash_probe", context=context)
        for topic, msgtype in types.items():
            node.create_publisher(_class(msgtype), topic, 1)
        return {topic: str(node.get_publishers_info_by_topic(topic)[0].topic_type_hash) for topic in types}
    finally:
        rclpy.shutdown(context=context)


def test_type_hashes_equal_rclpys(bag):
    path, _ = bag
    want = _rclpy_type_hashes(TYPES)
    assert all(h.startswith("RIHS01_") for h in want.values())
    with _mcap(path).open("rb") as f:
        summary = make_reader(f).get_summary()
    got = {c.topic: c.metadata["topic_type_hash"] for c in summary.channels.values()}
    assert got == want
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert {t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
            for t in info["topics_with_message_count"]} == want
    for channel in summary.channels.values():  # the channel QoS string is YAML for the same profile
        (profile,) = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert profile["reliability"] == "reliable"


def _installed_msg(msgtype: str) -> str:
    pkg, _, name = msgtype.split("/")
    for prefix in os.environ["AMENT_PREFIX_PATH"].split(os.pathsep):
        path = Path(prefix) / "share" / pkg / "msg" / f"{name}.msg"
        if path.is_file():
            return path.read_text()
    raise AssertionError(f"{msgtype}.msg not installed")


def test_schema_is_the_msg_text_with_its_dependencies(bag):
    path, _ = bag
    with _mcap(path).open("rb") as f:
        schemas = {s.name: s for s in make_reader(f).get_summary().schemas.values()}
    assert set(schemas) == set(TYPES.values())
    for name, schema in schemas.items():
        assert schema.encoding == "ros2msg"
        parts = schema.data.decode().split("\n" + "=" * 80 + "\n")
        assert parts[0] == _installed_msg(name)  # comments and units kept
        for part in parts[1:]:
            head, _, text = part.partition("\n")
            assert head.startswith("MSG: ")
            pkg, dep = head[5:].split("/")
            assert text == _installed_msg(f"{pkg}/msg/{dep}")
    lgs = schemas["wavedriver_msgs/msg/LgsState"].data.decode()
    assert "# m, spacecraft position" in lgs and "MSG: geometry_msgs/Vector3" in lgs
    assert lgs.count("MSG: builtin_interfaces/Time") == 1


def test_zstd_chunks_are_compressed(tmp_path):
    messages = _messages(2000, n_modes=111)
    _write(tmp_path / "z", messages)
    _write(tmp_path / "n", messages, compression="none")
    with _mcap(tmp_path / "z").open("rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(c.compression == "zstd" for c in chunks)
    ratio = sum(c.uncompressed_size for c in chunks) / sum(len(c.data) for c in chunks)
    size_z, size_n = _mcap(tmp_path / "z").stat().st_size, _mcap(tmp_path / "n").stat().st_size
    print(f"zstd chunk ratio {ratio:.2f}, file {size_n / 1e6:.2f} MB -> {size_z / 1e6:.2f} MB")
    assert ratio > 1.2 and size_z < size_n / 1.2


@pytest.mark.parametrize("preset, level, chunk_size", [("zstd", 3, 1024 * 1024), ("zstd_fast", -5, 768 * 1024),
                                                       ("zstd_small", 19, 4 * 1024 * 1024)])
def test_each_preset_writes_chunks_at_its_zstd_level_and_size(tmp_path, preset, level, chunk_size):
    """rosbag2's MCAP presets (mcap C++ 1.3.0 levels): each chunk is exactly what zstandard gives at that level,
    no chunk is larger than the preset's size, every reader opens the bag."""
    import zstandard

    from wavedriver_sim.bag import mcap_ext
    from wavedriver_sim.bag.write import PRESETS

    assert not mcap_ext.missing_internals()
    assert (PRESETS[preset].level or 3, PRESETS[preset].chunk_size) == (level, chunk_size)
    messages = _messages(3000, n_modes=111)
    _write(tmp_path / preset, messages, compression=preset)
    with _mcap(tmp_path / preset).open("rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) >= 2 and all(c.compression == "zstd" for c in chunks)
    assert all(c.uncompressed_size <= chunk_size + 64 * 1024 for c in chunks[:-1])  # a chunk closes past its size
    assert max(c.uncompressed_size for c in chunks) >= 0.9 * min(chunk_size, sum(c.uncompressed_size for c in chunks))
    for chunk in chunks:
        raw = zstandard.decompress(chunk.data)
        assert zstandard.ZstdCompressor(level=level).compress(raw) == chunk.data
    with Reader(tmp_path / preset) as reader:
        assert sum(1 for _ in reader.messages()) == len(messages)


def test_presets_order_the_sizes_and_leave_other_mcap_writers_at_the_default_level(tmp_path):
    import io

    import zstandard
    from mcap.writer import Writer

    from wavedriver_sim.graph import messages as wire

    # deterministic bytes (rclpy leaves CDR padding uninitialised) with some structure: whole pm, a random walk
    rng = np.random.default_rng(2)
    walk = np.cumsum(np.round(rng.standard_normal((6000, 111)) * 3), axis=0) * 1e-12
    modal = wire.message("wavedriver_msgs/msg/ModalCoefficients")
    frames = [("/telescope/residual", (k + 1) * FRAME_NS, wire.encode(modal(
        header=wire.header((k + 1) * FRAME_NS, "pupil"), frame=k, basis="eac1", first_mode=0,
        coefficients=wire.float64s(walk[k])))) for k in range(len(walk))]
    sizes = {}
    for preset in ("zstd_small", "zstd", "zstd_fast", "none"):
        write_bag(tmp_path / preset, {"/telescope/residual": TYPES["/telescope/residual"]}, frames, compression=preset)
        sizes[preset] = _mcap(tmp_path / preset).stat().st_size
    assert sizes["zstd_small"] < sizes["zstd"] < sizes["zstd_fast"] < sizes["none"], sizes
    plain = io.BytesIO()  # an mcap writer of somebody else's, after ours: zstandard's default level
    w = Writer(plain, chunk_size=1024)
    w.start()
    schema = w.register_schema("s", "none", b"")
    channel = w.register_channel("/x", "raw", schema)
    w.add_message(channel, 0, b"abc" * 400, 0)
    w.finish()
    with contextlib.closing(io.BytesIO(plain.getvalue())) as f:
        chunk = next(r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk))
    assert chunk.data == zstandard.compress(zstandard.decompress(chunk.data))


def _serialized(messages):
    """Messages serialized once (rclpy leaves CDR alignment padding uninitialised, so serialising
    the same message twice need not give the same bytes)."""
    return [(topic, t, serialize_message(m)) for topic, t, m in messages]


def test_same_input_same_bytes(tmp_path):
    messages = _serialized(_messages(50))
    _write(tmp_path / "a" / "run", messages)
    _write(tmp_path / "b" / "run", messages)
    for name in ("run_0.mcap", "metadata.yaml"):
        assert (tmp_path / "a/run" / name).read_bytes() == (tmp_path / "b/run" / name).read_bytes()


def test_bad_input_names_what(tmp_path):
    (tmp_path / "exists").mkdir()
    with pytest.raises(BagWriteError, match="exists already"):
        BagWriter(tmp_path / "exists").open()
    with pytest.raises(BagWriteError, match="lz4"):
        BagWriter(tmp_path / "x", compression="lz4")
    with BagWriter(tmp_path / "y") as w:
        with pytest.raises(BagWriteError, match="nope_msgs/msg/Missing"):
            w.add_connection("/m", "nope_msgs/msg/Missing")
        w.add_connection("/a", "std_msgs/msg/String")
        with pytest.raises(BagWriteError, match="/a added twice"):
            w.add_connection("/a", "std_msgs/msg/String")


KILLED_WRITER = """
import sys, time
sys.path.insert(0, {tests!r})
from test_bag_writer import _messages, TYPES, QOS, DATA_QOS
from rclpy.serialization import serialize_message
from wavedriver_sim.bag.write import BagWriter
w = BagWriter({path!r}, chunk_size=64 * 1024)  # as the recorder writes
w.open()
conns = {{t: w.add_connection(t, m, offered_qos_profiles=[QOS.get(t, DATA_QOS)]) for t, m in TYPES.items()}}
for i, (topic, t, msg) in enumerate(_messages(3000)):
    w.write(conns[topic], t, serialize_message(msg))
print("written", flush=True)
time.sleep(60)  # killed here, before close()
"""


def test_killed_writer_leaves_every_complete_chunk(tmp_path):
    """SIGKILL a process that has written 3000 frames and not closed the bag: no footer, no
    metadata.yaml.  bag_io reads every message of the complete chunks, in order, and says what was lost."""
    import signal
    import subprocess
    import sys

    from wavedriver_sim.bag import read as bag_io
    path = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER.format(tests=str(Path(__file__).parent),
                                                                         path=str(path))],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "written"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert not (path / "metadata.yaml").exists()
    mcap = _mcap(path)
    with mcap.open("rb") as f:  # the independent count: chunks the mcap stream reader can open
        complete = 0
        with contextlib.suppress(McapError):  # the end of the file, where the footer should be
            for record in StreamReader(f).records:
                complete += type(record).__name__ == "Message"
    assert complete > 1000
    notes: list[str] = []
    got = list(bag_io.iter_raw(path, notes=notes))
    assert len(got) == complete
    assert any("truncated" in n and f"recovered {complete} messages" in n for n in notes)
    frames = [typestore().deserialize_cdr(d, t).frame for topic, t, _, d in got
              if topic == "/telescope/residual"]
    assert frames == list(range(len(frames)))
    data = bag_io.read_bag(path)
    assert data.streams["/telescope/residual"].n_frames == len(frames)
    assert data.scenario == {"seed": 1, "units": "m rms"}  # from the topic: no metadata.yaml


def test_cut_file_keeps_only_whole_chunks(tmp_path):
    """A file cut at any byte: the messages read are exactly those of the chunks before the cut."""
    from wavedriver_sim.bag import read as bag_io
    _write(tmp_path / "full", _messages(1500), chunk_size=32 * 1024, compression="none")
    data = _mcap(tmp_path / "full").read_bytes()
    with _mcap(tmp_path / "full").open("rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    per_chunk = []
    for c in chunks:
        from mcap.stream_reader import breakup_chunk
        per_chunk.append(sum(type(r).__name__ == "Message" for r in breakup_chunk(c)))
    cut = tmp_path / "cut"
    cut.mkdir()
    for fraction in (0.35, 0.8):
        (cut / "cut_0.mcap").write_bytes(data[: int(len(data) * fraction)])
        notes: list[str] = []
        got = list(bag_io.iter_raw(cut, notes=notes))
        assert 0 < len(got) and len(got) in np.cumsum(per_chunk)
        assert len(got) < sum(per_chunk)
        assert any("truncated" in n for n in notes)


def test_write_failure_is_reported_naming_the_bag(tmp_path):
    import errno

    def full(_data):
        raise OSError(errno.ENOSPC, "No space left on device")

    w = BagWriter(tmp_path / "full", chunk_size=4096)
    w.open()
    conn = w.add_connection("/telescope/residual", TYPES["/telescope/residual"])
    w._file.write = full  # the disk fills up: the next chunk cannot be written
    payload = serialize_message(_messages(1)[1][2])
    with pytest.raises(BagWriteError, match=f"writing bag {tmp_path / 'full'} failed: No space left"):
        for k in range(1000):
            w.write(conn, k, payload)
        w.close()
