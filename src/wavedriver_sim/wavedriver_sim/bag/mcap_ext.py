"""What WaveDriver takes from the ``mcap`` library beyond its public API, in one place: the zstd level.

The mcap writer (``mcap.writer.Writer``, mcap 1.6) compresses each chunk with ``zstandard.compress(data)``, the
zstandard module's one-shot call at its default level 3, and offers no level.  rosbag2's MCAP presets
(``zstd_fast``, ``zstd_small``) are levels, so :func:`install` puts :class:`_ZstdModule` in place of the
``zstandard`` name inside ``mcap.writer``: the same module for every other use, whose ``compress`` uses the
compressor a :class:`wavedriver_sim.bag.write.BagWriter` made active (:func:`use`) around its own calls into the
mcap writer, and zstandard's own ``compress`` otherwise (any other writer, and the default preset: bytes as
before).  :func:`missing_internals` names what an mcap release no longer has; ``tests/test_bag_writer.py``
checks it, and that a chunk's bytes are what a zstandard compressor at the preset's level gives.
"""
from __future__ import annotations

import threading
from typing import Any

#: (module, attribute) of mcap that this module relies on.
INTERNALS: tuple[tuple[str, str], ...] = (
    ("mcap.writer", "zstandard"),
    ("mcap.writer", "Writer"),
)

_active = threading.local()  # .compressor: the zstandard.ZstdCompressor of the BagWriter calling mcap now, or None


class _ZstdModule:
    """Stands in for the ``zstandard`` module inside ``mcap.writer``."""

    def __init__(self, module: Any):
        self._module = module

    def __getattr__(self, name: str) -> Any:
        return getattr(self._module, name)

    def compress(self, data: bytes, level: int = 3) -> bytes:
        compressor = getattr(_active, "compressor", None)
        if compressor is None:
            return self._module.compress(data, level)
        return compressor.compress(data)


def missing_internals() -> list[str]:
    """The entries of :data:`INTERNALS` the installed mcap lacks, as ``module.attribute``."""
    import importlib

    out = []
    for module, attribute in INTERNALS:
        try:
            if not hasattr(importlib.import_module(module), attribute):
                out.append(f"{module}.{attribute}")
        except ImportError:
            out.append(f"{module}.{attribute}")
    return out


def install() -> None:
    """Put :class:`_ZstdModule` in place of ``mcap.writer.zstandard`` (idempotent)."""
    import mcap.writer

    if not isinstance(mcap.writer.zstandard, _ZstdModule):
        mcap.writer.zstandard = _ZstdModule(mcap.writer.zstandard)  # type: ignore[assignment]


def compressor(level: int | None):
    """A zstandard compressor at ``level``; None for zstandard's default level (3, what mcap uses)."""
    if level is None:
        return None
    import zstandard

    return zstandard.ZstdCompressor(level=level)


def use(active) -> None:
    """Make ``active`` (a compressor, or None for the default) the one mcap's chunks use in this thread."""
    _active.compressor = active
