"""A deadline for a blocking teardown: past it, the process exits with a chosen status.

Why: Fast DDS 2.14 (Jazzy's rmw_fastrtps) can deadlock a participant's event thread when a remote
endpoint leaves while a participant-liveliness check runs (eProsima/Fast-DDS#6502, open). Destroying a
node then blocks for ever inside rclpy, which holds the GIL while it waits, so neither signal handlers
nor Python threads run again, and Ctrl-C does nothing. The deadline is a POSIX timer whose expiry
starts a thread (SIGEV_THREAD) that calls libc's ``_exit(status)``: it needs no GIL.

Everything the process owes its user (a closed bag, printed results) must be done before the block;
the teardown itself only releases DDS resources (a process ended this way leaves its shared-memory
files in /dev/shm, as a killed one does: ``fastdds shm clean``). Where the timer API is missing (not
Linux/glibc) the block runs unguarded.
"""
from __future__ import annotations

import ctypes
import sys
from collections.abc import Iterator
from contextlib import contextmanager

TEARDOWN_TIMEOUT_S = 10.0  # a clean rclpy teardown of one process takes well under 1 s here
_CLOCK_MONOTONIC = 1
_SIGEV_THREAD = 2


class _SigVal(ctypes.Union):
    _fields_ = [("sival_int", ctypes.c_int), ("sival_ptr", ctypes.c_void_p)]


class _SigEvent(ctypes.Structure):  # glibc's struct sigevent (64 bytes)
    _fields_ = [("sigev_value", _SigVal), ("sigev_signo", ctypes.c_int), ("sigev_notify", ctypes.c_int),
                ("sigev_notify_function", ctypes.c_void_p), ("sigev_notify_attributes", ctypes.c_void_p),
                ("_pad", ctypes.c_byte * 32)]


class _TimeSpec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _ITimerSpec(ctypes.Structure):
    _fields_ = [("it_interval", _TimeSpec), ("it_value", _TimeSpec)]


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    libc = ctypes.CDLL(None, use_errno=True)
    return libc if hasattr(libc, "timer_create") and hasattr(libc, "_exit") else None


@contextmanager
def exit_deadline(seconds: float, status: int) -> Iterator[None]:
    """Run the block; if it is still running after ``seconds`` (s), the process exits with ``status``."""
    libc = _libc()
    timer = ctypes.c_void_p()
    armed = False
    if libc is not None:
        event = _SigEvent(sigev_notify=_SIGEV_THREAD,
                          sigev_notify_function=ctypes.cast(libc._exit, ctypes.c_void_p).value)
        event.sigev_value.sival_int = int(status)
        if libc.timer_create(_CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(timer)) == 0:
            whole = int(seconds)
            spec = _ITimerSpec(it_value=_TimeSpec(whole, int((seconds - whole) * 1e9)))
            armed = libc.timer_settime(timer, 0, ctypes.byref(spec), None) == 0
            if not armed:
                libc.timer_delete(timer)
    try:
        yield
    finally:
        if armed:
            libc.timer_delete(timer)
