"""The engine for studies with many independent points: dask.distributed.

By default a LocalCluster on this machine, one single-threaded worker *process* per core
(processes: the points are numpy- and subprocess-heavy and must not share a GIL), scheduler and
dashboard on 127.0.0.1 only.  ``--scheduler tcp://HOST:PORT`` uses an existing cluster instead
(started with ``dask scheduler`` and one ``dask worker`` per host, in the built environment).

Every command that runs points takes the same two flags (:func:`add_engine_arguments`) and runs
them through :func:`run_points`, which yields results in completion order with a tqdm bar.
"""
from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from wavedriver_sim.errors import InputError, require

LOCALHOST = "127.0.0.1"
WORKER_WAIT_S = 60.0  # an existing cluster must have a worker within this (steady) time


def add_engine_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup, serial: bool = False) -> None:
    """``--workers N | --scheduler ADDRESS`` (mutually exclusive); ``serial``: also ``--serial``."""
    group = parser.add_mutually_exclusive_group()
    if serial:
        group.add_argument("--serial", action="store_true",
                           help="run every point in this process, one after another (no dask cluster)")
    group.add_argument("--workers", type=int, metavar="N",
                       help=f"worker processes of the local dask cluster (default: one per core, {os.cpu_count()})")
    group.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on an existing dask cluster, e.g. tcp://127.0.0.1:8786 (see 'dask scheduler', "
                            "'dask worker')")


def check_engine_arguments(args: argparse.Namespace) -> None:
    """InputError for a bad --workers / --scheduler, before anything starts."""
    workers = getattr(args, "workers", None)
    require(workers is None or 1 <= workers <= 1024, f"--workers must be in [1, 1024], got {workers!r}")
    address = getattr(args, "scheduler", None)
    require(address is None or "://" in address or ":" in address,
            f"--scheduler expects an address such as tcp://HOST:PORT, got {address!r}")


@dataclass(frozen=True)
class EngineInfo:
    """Where the points ran: the scheduler's address and the number of workers."""

    scheduler: str
    workers: int

    def to_json_dict(self) -> dict[str, Any]:
        return {"scheduler": self.scheduler, "workers": self.workers}


@contextlib.contextmanager
def open_client(workers: int | None = None, scheduler: str | None = None) -> Iterator[Any]:
    """A dask ``Client``: to ``scheduler`` if given, else to a fresh loopback LocalCluster of ``workers``.

    The cluster (when local) and the client are closed on exit, including on Ctrl-C.  An existing
    cluster must have a worker within WORKER_WAIT_S (a worker started just before may still be joining).
    """
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"--scheduler {scheduler}: cannot connect: {exc}") from exc
        with client:
            try:
                client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except TimeoutError:
                raise InputError(f"--scheduler {scheduler}: no worker joined within {WORKER_WAIT_S:g} s "
                                 f"(start one with 'dask worker {scheduler}')") from None
            yield client
        return
    n = workers or os.cpu_count() or 1
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host=LOCALHOST,
                      dashboard_address=f"{LOCALHOST}:0", silence_logs=logging.ERROR) as cluster:
        with Client(cluster) as client:
            yield client


def engine_info(client: Any) -> EngineInfo:
    return EngineInfo(scheduler=str(client.scheduler.address), workers=len(client.scheduler_info()["workers"]))


def run_points(client: Any, fn: Callable[[Any], Any], items: Sequence[Any], *, description: str = "points",
               already_done: int = 0, total: int | None = None, progress: bool = True,
               ) -> Iterable[tuple[int, Any]]:
    """Run ``fn(item)`` for every item on the cluster; yield ``(index, result)`` as each finishes.

    ``fn`` must catch its own failures and return them as a result (a point that fails is data,
    not an exception).  Each item is a separate task (``pure=False``: reruns are never merged).
    The tqdm bar (stderr) counts ``already_done`` (e.g. cached) points as done.
    """
    from dask.distributed import as_completed
    from tqdm import tqdm

    total = len(items) + already_done if total is None else total
    futures = [client.submit(fn, item, pure=False) for item in items]
    index = {f.key: i for i, f in enumerate(futures)}
    with tqdm(total=total, initial=already_done, desc=description, unit="pt", file=sys.stderr,
              disable=not progress, dynamic_ncols=True) as bar:
        try:
            for future in as_completed(futures):
                result = future.result()
                bar.update(1)
                yield index[future.key], result
        finally:
            client.cancel([f for f in futures if not f.done()])


def ordered_map(client: Any, description: str = "points", progress: bool = True) -> Callable[..., list]:
    """A ``map_points(fn, items) -> list`` that runs on ``client``, results in the items' order."""
    def map_points(fn: Callable[[Any], Any], items: Sequence[Any]) -> list:
        items = list(items)
        results: list[Any] = [None] * len(items)
        for i, result in run_points(client, fn, items, description=description, progress=progress):
            results[i] = result
        return results
    return map_points


def serial_map(fn: Callable[[Any], Any], items: Sequence[Any]) -> list:
    """``map_points`` in this process, one item after another."""
    return [fn(item) for item in items]


@contextlib.contextmanager
def point_map(args: argparse.Namespace, description: str = "points") -> Iterator[Callable[..., list]]:
    """The ``map_points`` the engine flags ask for: serial (--serial), or on a dask cluster."""
    check_engine_arguments(args)
    if getattr(args, "serial", False):
        yield serial_map
        return
    with open_client(args.workers, args.scheduler) as client:
        yield ordered_map(client, description)
