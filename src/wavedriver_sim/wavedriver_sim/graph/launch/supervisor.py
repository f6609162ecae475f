"""The processes of a launch: start each node (or the composed process), watch them, stop them in order.

A child dies with its parent (Linux ``PR_SET_PDEATHSIG``), so no orphan graph lingers on its ROS domain; the
nodes the manifest marks ``scheduling: batch`` start under ``SCHED_BATCH``.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from wavedriver_sim.graph.launch.plan import child_env

STOP_GRACE_S = 10.0


class NodeDied(RuntimeError):
    def __init__(self, name: str, code: int):
        super().__init__(f"node '{name}' exited with code {code}")
        self.name = name


def die_with_parent() -> None:
    """In a child process (Linux): SIGTERM when its parent dies, so no orphan graph lingers on its domain."""
    import ctypes

    pr_set_pdeathsig = 1
    try:
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)
    except (OSError, AttributeError):  # not Linux
        pass


SCHED_BATCH: int | None = getattr(os, "SCHED_BATCH", None)  # Linux only


def _batch_child() -> None:
    """In a node process before exec: SCHED_BATCH for it and every thread it starts (the launcher checks)."""
    die_with_parent()
    if SCHED_BATCH is not None:
        try:
            os.sched_setscheduler(0, SCHED_BATCH, os.sched_param(0))
        except OSError:
            pass


_STOP_REQUESTED = threading.Event()


def stop_requested(signum: int, frame: object) -> None:
    """SIGINT / SIGTERM: KeyboardInterrupt now, and again at the next poll if something swallowed it."""
    _STOP_REQUESTED.set()
    raise KeyboardInterrupt


class Supervisor:
    """Start node processes, watch them, stop them in order."""

    def __init__(self, run_dir: Path, domain_id: int):
        self.run_dir = run_dir
        self.env = child_env(domain_id)
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.expect_exit = False

    def start(self, name: str, argv: list[str], scheduling: str = "normal") -> None:
        """Start a node process; ``scheduling`` 'batch': under Linux's SCHED_BATCH (manifest ``scheduling``)."""
        log = self.run_dir / f"{name}.log"
        self.logs[name] = log
        batch = scheduling == "batch" and SCHED_BATCH is not None
        with open(log, "wb") as fh:
            proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, env=self.env, start_new_session=True,
                                    preexec_fn=_batch_child if batch else die_with_parent)
        self.procs[name] = proc
        try:
            applied = not batch or os.sched_getscheduler(proc.pid) == SCHED_BATCH
        except OSError:  # exited already: poll() reports it
            applied = True
        if not applied:
            print(f"[launch] warning: {name} runs under the default scheduling policy, not SCHED_BATCH "
                  "(the kernel refused it)", file=sys.stderr)

    def poll(self) -> None:
        """NodeDied naming the first process that exited while the graph still needs it; KeyboardInterrupt
        if a stop was requested (an interrupt raised inside an rclpy callback can be lost)."""
        if _STOP_REQUESTED.is_set():
            raise KeyboardInterrupt
        if self.expect_exit:
            return
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is not None:
                raise NodeDied(name, code)

    def tail(self, name: str, lines: int = 15) -> str:
        text = log_tail(self.logs[name]).splitlines()
        return "\n".join("    " + line for line in text[-lines:])

    def wait_exit(self, timeout_s: float) -> list[str]:
        """Wait for every process to exit by itself; the names of those still running."""
        deadline = time.monotonic() + timeout_s
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        return [n for n, p in self.procs.items() if p.poll() is None]

    def stop(self, names: list[str]) -> None:
        """SIGINT the named processes, wait, then SIGKILL stragglers."""
        for name in names:
            proc = self.procs.get(name)
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + STOP_GRACE_S
        for name in names:
            proc = self.procs.get(name)
            if proc is None:
                continue
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                print(f"[launch] {name} did not stop within {STOP_GRACE_S:g} s: killed", file=sys.stderr)
                proc.kill()
                proc.wait()

    def stop_graph(self, names: list[str], recorder: str) -> None:
        """Stop ``names``, the ``recorder`` process last: it is signalled once the others have exited, so the
        bag it closes holds every message they published."""
        self.stop([n for n in names if n != recorder])
        self.stop([n for n in names if n == recorder])


def log_tail(log: Path, max_bytes: int = 16384) -> str:
    """The last ``max_bytes`` of a node log (it grows all run long), "" if it cannot be read."""
    try:
        with log.open("rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - max_bytes))
            return f.read().decode(errors="replace")
    except OSError:
        return ""

