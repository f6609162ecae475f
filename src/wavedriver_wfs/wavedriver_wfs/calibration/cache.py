"""Calibrated frame sensors on disk, so a WFS node that has run once starts without the optics (hcipy).

An entry holds a :class:`~wavedriver_wfs.sensors.frame.FrameSensor`'s arrays (``.npz``, no pickles),
keyed by a SHA-256 of the sensor's arguments, the WaveDriver code version
(:func:`wavedriver_sim.code_version.code_version`) and the hcipy and numpy versions, so an edit of
any sensor model or a new library calibrates afresh.  Entries are written atomically (``cache_dir.save_npz_atomic``):
processes may share a cache.  Directory: ``$WAVEDRIVER_CACHE``, else ``~/.cache/wavedriver``, as the
lantern's transfer matrices.  Every code version adds its own entries, so after each store the least
recently used entries are removed while the directory holds more than MAX_BYTES (a removed entry is
only calibrated again when next needed).
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np

from wavedriver_sim.code_version import code_version
from wavedriver_wfs.cache_dir import default_cache_dir, save_npz_atomic
from wavedriver_wfs.sensors.frame import FRAME_ARRAYS, FrameSensor

SUBDIR = "frame_sensors"
UNCACHED_ARGS = ("progress",)  # make_sensor arguments that do not change the calibration
MAX_BYTES = 256 * 2**20  # the entries kept: about 70 calibrations of the EAC1 PCWFS segment sensor


def entry_path(cache_dir: Path, name: str, pupil: str, modes: str, pixels_per_pupil: int | None,
               **kwargs: Any) -> Path:
    """Where the calibration of ``make_sensor(name, pupil, modes, pixels_per_pupil, **kwargs)`` is stored."""
    key = {"sensor": [name, pupil, modes, pixels_per_pupil],
           "kwargs": {k: v for k, v in sorted(kwargs.items()) if k not in UNCACHED_ARGS},
           "code": code_version(), "hcipy": version("hcipy"), "numpy": np.__version__}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:24]
    return Path(cache_dir) / SUBDIR / f"{name}-{pupil}-{modes}-{digest}.npz"


def frame_sensor(name: str, pupil: str, modes: str, pixels_per_pupil: int | None = None,
                 cache_dir: Path | None = None, **kwargs: Any) -> tuple[FrameSensor, bool]:
    """The FrameSensor of ``make_sensor(name, pupil, modes, pixels_per_pupil, **kwargs)`` and whether it came
    from the cache; a missing or unreadable entry is calibrated (importing the optics) and stored."""
    path = entry_path(cache_dir or default_cache_dir(), name, pupil, modes, pixels_per_pupil, **kwargs)
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as f:
                stored = {k: f[k] for k in FRAME_ARRAYS}
                loaded = FrameSensor(**stored, normalisation=str(f["normalisation"]))
            _mark_used(path)
            return loaded, True
        except (OSError, ValueError, KeyError) as exc:  # a damaged entry: calibrate again, replace it
            print(f"calibration cache: {path} unreadable ({exc}); calibrating again", file=sys.stderr)
    sensor = calibrate(name, pupil, modes, pixels_per_pupil, **kwargs)
    save_npz_atomic(path, **sensor.arrays(), normalisation=np.array(sensor.normalisation))
    prune(path.parent, keep=path)
    return sensor, False


def _mark_used(path: Path) -> None:
    """Entries are pruned least recently used first: a load counts as a use (the file's mtime)."""
    try:
        os.utime(path)
    except OSError:  # removed by another process meanwhile, or a read-only cache: nothing to mark
        pass


def prune(directory: Path, max_bytes: int | None = None, keep: Path | None = None) -> list[Path]:
    """Remove the least recently used entries of ``directory`` (never ``keep``) until they total at most
    ``max_bytes`` (default MAX_BYTES); returns the removed paths.  Files being written (their temporaries,
    wavedriver_sim.atomic_file) do not match ``*.npz`` and are left alone."""
    max_bytes = MAX_BYTES if max_bytes is None else max_bytes
    entries = []
    for path in Path(directory).glob("*.npz"):
        try:
            st = path.stat()
        except FileNotFoundError:  # pruned by another process
            continue
        entries.append((st.st_mtime, st.st_size, path))
    total = sum(size for _, size, _ in entries)
    removed = []
    for _, size, path in sorted(entries):
        if total <= max_bytes:
            break
        if path == keep:
            continue
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        total -= size
        removed.append(path)
    return removed


def calibrate(name: str, pupil: str, modes: str, pixels_per_pupil: int | None = None, **kwargs: Any) -> FrameSensor:
    """The FrameSensor of ``make_sensor(name, pupil, modes, pixels_per_pupil, **kwargs)``, calibrated from the
    optical model (which imports hcipy; the result keeps it as ``sensor``)."""
    from wavedriver_wfs.sensors.registry import make_sensor

    return FrameSensor.from_sensor(make_sensor(name, pupil, modes, pixels_per_pupil, **kwargs))
