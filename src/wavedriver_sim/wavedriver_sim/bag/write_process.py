"""A bag writer in a child process: the recorder's MCAP encoding, chunk compression and file writes on another core.

:class:`BagWriterProcess` has the calls of :class:`~wavedriver_sim.bag.write.BagWriter` the recorder makes
(``set_custom_data``, ``open``, ``add_connection``, ``write``, ``close``) plus ``flush``; the child
(``python -m wavedriver_sim.bag.write_process``) runs a ``BagWriter`` on the same calls in the same order, so the
bag's bytes are the ones an inline writer gives.  ``write`` only appends to a batch; ``flush`` sends the batch
down a pipe as one pickle (the recorder flushes once per drain), so the lockstep thread pays a pickle and a pipe
write per batch instead of the mcap writer's Python per message, and no GIL is shared (a worker thread was
slower: docs/decisions.md).

The child can be started ahead of its bag (:func:`spawn`, the recorder does it when the node is created): it
imports the writer and builds the message typestore (together about 0.4 s) while the graph starts.

Opening and adding topics do not wait for the child: their checks (the path free, the type known, the topic new)
run in the caller with the inline writer's words, and :meth:`BagWriterProcess.sync` waits until the child has
done them (the recorder syncs when it activates, so a child still starting delays nothing before).  Failures keep
their words: the child's (cannot create the bag, disk full) come back with the next ``sync``, ``flush`` or
``close``, and so does its death.  The child ignores SIGINT and SIGTERM (the recorder closes the bag on them);
when its pipe closes without a ``close`` (the recorder's process was killed), it closes the bag itself, with
everything it was sent: the bag is then complete, metadata.yaml included.
"""
from __future__ import annotations

import json
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any, BinaryIO

from wavedriver_sim.bag.write import (
    DEFAULT_PRESET,
    BagWriteError,
    BagWriter,
    Connection,
    Qos,
    check_custom_data,
    check_new_bag,
    check_options,
    connection_type,
)
from wavedriver_sim.graph.messages import typestore

_LENGTH = struct.Struct("!Q")  # each request: its pickle's length, then the pickle


def spawn() -> subprocess.Popen:
    """A writer child started ahead of its bag (give it to :class:`BagWriterProcess`, or end it with
    :func:`discard`); it gets ready (imports, typestore) while the caller goes on."""
    return subprocess.Popen([sys.executable, "-m", __name__], stdin=subprocess.PIPE, stdout=subprocess.PIPE)


def discard(child: subprocess.Popen) -> None:
    """End a child from :func:`spawn` that was given no bag (it exits at the end of its pipe)."""
    child.communicate()


class BagWriterProcess:
    """``BagWriter(path, compression, chunk_size)`` run by a child process (see the module's docstring);
    ``child``: one from :func:`spawn` to use (it then belongs to this writer), else ``open`` starts one."""

    def __init__(self, path: Path | str, compression: str = DEFAULT_PRESET, chunk_size: int | None = None,
                 child: subprocess.Popen | None = None):
        check_options(compression, chunk_size)  # the inline writer's checks and words, before any child
        self.path, self.compression, self.chunk_size = Path(path), compression, chunk_size
        self.custom_data: dict[str, str] = {}
        self.connections: list[Connection] = []
        self._batch: list[tuple[int, int, bytes]] = []
        self._spare = child  # started, not yet given the bag
        self._child: Any = None  # the subprocess.Popen, once open
        self._closed = False

    def __enter__(self) -> BagWriterProcess:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def set_custom_data(self, key: str, value: str) -> None:
        """A ``custom_data`` entry of the metadata (strings only)."""
        check_custom_data(key, value)
        self.custom_data[key] = value
        if self._child is not None:
            self._send(("custom", key, value))

    def open(self) -> None:
        """Start the child (unless one was given) and have it create the bag, without waiting (:meth:`sync`):
        BagWriteError at once if the path exists, from ``sync`` if the child cannot create it."""
        check_new_bag(self.path)
        self._child, self._spare = self._spare or spawn(), None
        self._send(("open", str(self.path), self.compression, self.chunk_size, dict(self.custom_data)))

    def add_connection(self, topic: str, msgtype: str, *, offered_qos_profiles=()) -> Connection:
        """Register ``topic`` of ``msgtype`` (as BagWriter.add_connection: its errors at once), without waiting."""
        if self._child is None or self._closed:
            raise BagWriteError(f"bag {self.path} is not open")
        _, digest = connection_type(self.path, topic, msgtype, {c.topic for c in self.connections})
        profiles = [Qos.of(p) for p in offered_qos_profiles]
        conn = Connection(len(self.connections) + 1, topic, msgtype, profiles, digest)  # the child's key for it
        self._send(("connection", conn.id, topic, msgtype, profiles))
        self.connections.append(conn)
        return conn

    def sync(self) -> None:
        """Wait until the child has done what it was sent (the bag created, its topics registered); BagWriteError
        with the child's words if it could not."""
        if self._child is None or self._closed:
            raise BagWriteError(f"bag {self.path} is not open")
        self._call(("sync",))

    def write(self, conn: Connection, timestamp: int, data: bytes | memoryview) -> None:
        """Append one serialized message to the batch the next ``flush`` sends; timestamp: ns."""
        if self._child is None or self._closed:
            raise BagWriteError(f"bag {self.path} is not open")
        self._batch.append((conn.id, timestamp, data if isinstance(data, bytes) else bytes(data)))
        conn.msgcount += 1

    def flush(self) -> None:
        """Send the batch to the child; BagWriteError if the child has failed or died since the last look (once:
        the writer is closed after it)."""
        if self._closed:
            return
        if self._batch:
            batch, self._batch = self._batch, []
            self._send(("batch", batch))
        self._check()

    def close(self) -> None:
        """Send what is left, let the child finish the bag and wait for it; idempotent."""
        spare, self._spare = self._spare, None
        if spare is not None:  # never opened
            discard(spare)
        if self._child is None or self._closed:
            return
        self.flush()
        self._closed = True
        try:
            self._call(("close",))
        finally:
            self._child.stdin.close()
            self._child.wait()

    # --- the pipe ------------------------------------------------------------------------------
    def _send(self, request: tuple) -> None:
        data = pickle.dumps(request, protocol=pickle.HIGHEST_PROTOCOL)
        try:
            self._child.stdin.write(_LENGTH.pack(len(data)))
            self._child.stdin.write(data)
            self._child.stdin.flush()
        except (BrokenPipeError, OSError):
            self._died()

    def _call(self, request: tuple) -> Any:
        self._send(request)
        return self._answer(self._child.stdout.readline())

    def _check(self) -> None:
        """Raise what the child reported without being asked (a write failure), or its death."""
        if select.select([self._child.stdout], [], [], 0)[0]:
            self._answer(self._child.stdout.readline())

    def _answer(self, line: bytes) -> Any:
        if not line:
            self._died()
        answer = json.loads(line)
        if "error" in answer:
            self._end()
            raise BagWriteError(answer["error"])
        return answer["ok"]

    def _died(self):
        """The pipe broke: raise the child's last error if it gave one before it ended, else its exit code."""
        errors = [json.loads(line)["error"] for line in self._end().splitlines() if b'"error"' in line]
        if errors:
            raise BagWriteError(errors[-1])
        raise BagWriteError(f"writing bag {self.path} failed: its writer process exited with code "
                            f"{self._child.returncode}; messages after the failure are lost")

    def _end(self) -> bytes:
        """Close the pipe, wait for the child to end and return what it answered unasked meanwhile."""
        self._closed = True
        try:
            self._child.stdin.close()
        except OSError:  # a broken pipe's unsent bytes
            pass
        rest = self._child.stdout.read()
        self._child.wait()
        return rest


def _read(stream: BinaryIO) -> tuple | None:
    """The next request, or None at the end of the pipe."""
    head = stream.read(_LENGTH.size)
    if len(head) < _LENGTH.size:
        return None
    (n,) = _LENGTH.unpack(head)
    data = stream.read(n)
    return pickle.loads(data) if len(data) == n else None


def serve(requests: BinaryIO, answers: BinaryIO) -> None:
    """The child's loop: run each request on a BagWriter; answer a sync, the close and every error (one JSON
    line each)."""
    def answer(**value) -> None:
        answers.write(json.dumps(value).encode() + b"\n")
        answers.flush()

    writer: Any = None  # the BagWriter, from the first request (open) on
    by_id: dict[int, Connection] = {}
    failed = False
    while (request := _read(requests)) is not None:
        op, *args = request
        if writer is None and op not in ("open", "sync", "close"):  # the open failed and said so
            continue
        try:
            if op == "open":
                path, compression, chunk_size, custom = args
                bag = BagWriter(Path(path), compression, chunk_size, custom_data=custom)
                bag.open()
                writer = bag
            elif op == "connection":
                key, topic, msgtype, profiles = args
                by_id[key] = writer.add_connection(topic, msgtype, offered_qos_profiles=profiles)
            elif op == "sync":
                answer(ok=None)
            elif op == "custom":
                writer.set_custom_data(*args)
            elif op == "batch" and not failed:
                for cid, timestamp, data in args[0]:
                    writer.write(by_id[cid], timestamp, data)
            elif op == "close":
                if writer is not None:
                    writer.close()
                answer(ok=None)
                return
        except BagWriteError as exc:  # the recorder reads it at its next sync, flush or close
            failed = True
            answer(error=str(exc))
            if op == "close":
                return
    if writer is not None and not failed:  # the recorder's process is gone: finish the bag with what it sent
        writer.close()


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the recorder closes the bag on a stop; so does its death
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    typestore()  # ready before the first request: the child may have been started ahead of its bag
    answers = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # a stray print goes to the log, not into the answers
    serve(sys.stdin.buffer, answers)
    return 0


if __name__ == "__main__":
    sys.exit(main())
