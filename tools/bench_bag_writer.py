"""Bag size and per-message write cost: a recorded bag re-written with bag_writer (zstd, none)
and with rosbags' Writer (the recorder's previous writer: metadata v8, uncompressed chunks).

    tools/bench_bag_writer.py BAG [--repeat 3] [--json]

Messages are loaded into memory first, so the times are the writers' own (serialisation
excluded: the bytes are the recorded CDR).  "caller": time spent in write() calls (what a
recorder callback waits for); "all threads": until close() returns.  Prints bag sizes (MB), write time per message (us)
and, for a graph that records M messages per simulated second at real-time factor F, the share
of wall time the writer takes.
"""
from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from wavedriver_sim import bag_io
from wavedriver_sim.bag_writer import BagWriter, Qos


def _load(path: Path):
    bag = bag_io.McapBag(path, [])
    topics = {t.name: t for t in bag.topics.values()}
    return topics, list(bag.messages()), (bag.end_ns - bag.start_ns) * 1e-9


def _write_ours(out: Path, topics, messages, compression: str, background: bool = True) -> float:
    with BagWriter(out, compression=compression, background=background) as w:
        conns = {n: w.add_connection(n, t.msgtype, offered_qos_profiles=[Qos(
            history=q["history"], depth=q["depth"], reliability=q["reliability"], durability=q["durability"])
            for q in t.offered_qos]) for n, t in topics.items()}
        t0 = time.perf_counter()
        for topic, t_ns, data in messages:
            w.write(conns[topic], t_ns, data)
        return time.perf_counter() - t0


def _write_inline(out: Path, topics, messages, compression: str) -> float:
    return _write_ours(out, topics, messages, compression, background=False)


def _write_rosbags(out: Path, topics, messages, _compression: str) -> float:
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = bag_io.typestore()
    with Writer(out, version=bag_io.ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {n: w.add_connection(n, t.msgtype, typestore=store) for n, t in topics.items()}
        t0 = time.perf_counter()
        for topic, t_ns, data in messages:
            w.write(conns[topic], t_ns, data)
        return time.perf_counter() - t0


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.iterdir())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bag", type=Path)
    parser.add_argument("--repeat", type=int, default=3, help="timed writes per writer (best kept)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    topics, messages, span_s = _load(args.bag)
    rows = {}
    tmp = Path(tempfile.mkdtemp(prefix="bench_bag_"))
    try:
        for label, write, compression in (("bag_writer zstd", _write_ours, "zstd"),
                                          ("bag_writer zstd inline", _write_inline, "zstd"),
                                          ("bag_writer none", _write_ours, "none"),
                                          ("rosbags v8 (uncompressed)", _write_rosbags, "none")):
            best, best_total, size = float("inf"), float("inf"), 0
            for i in range(args.repeat):
                out = tmp / f"run{i}"
                t0 = time.perf_counter()
                caller = write(out, topics, messages, compression)
                best_total = min(best_total, time.perf_counter() - t0)
                best = min(best, caller)
                size = _size(out)
                shutil.rmtree(out)
            rows[label] = {"size_MB": size / 1e6, "caller_s": best, "total_s": best_total,
                           "us_per_message": best / len(messages) * 1e6,
                           "total_us_per_message": best_total / len(messages) * 1e6}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rate = len(messages) / span_s
    doc = {"bag": str(args.bag), "messages": len(messages), "span_s": span_s, "messages_per_sim_s": rate,
           "writers": rows}
    if args.json:
        print(json.dumps(doc, indent=2))
        return
    print(f"{args.bag}: {len(messages)} messages over {span_s:.2f} s simulated ({rate:.0f} per simulated s)")
    for label, r in rows.items():
        share = r["us_per_message"] * 1e-6 * rate  # writer wall s per simulated s at RTF 1
        print(f"  {label:27s} {r['size_MB']:8.2f} MB  caller {r['us_per_message']:6.2f} us/message "
              f"(all threads, with close: {r['total_us_per_message']:6.2f})  caller share {100 * share:5.2f} % "
              f"of wall time at RTF 1 ({100 * share * 3:5.2f} % at RTF 3)")


if __name__ == "__main__":
    main()
