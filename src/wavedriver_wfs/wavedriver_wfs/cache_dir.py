"""Where WaveDriver keeps what it computes once per machine (lantern transfer matrices, calibrated sensors)."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from wavedriver_sim.atomic_file import replace_atomically


def default_cache_dir() -> Path:
    """``$WAVEDRIVER_CACHE``, else ``~/.cache/wavedriver``."""
    env = os.environ.get("WAVEDRIVER_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "wavedriver"


def save_npz_atomic(path: Path, **arrays: Any) -> None:
    """Write ``arrays`` to the ``.npz`` ``path`` atomically (processes sharing a cache never read a
    half-written entry; wavedriver_sim.atomic_file)."""
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:  # a file object: np.savez would append ".npz" to the temporary's name
            np.savez(f, **arrays)

    replace_atomically(path, write)
