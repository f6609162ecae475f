"""Where WaveDriver keeps what it computes once per machine (lantern transfer matrices, calibrated sensors)."""
from __future__ import annotations

import os
from pathlib import Path


def default_cache_dir() -> Path:
    """``$WAVEDRIVER_CACHE``, else ``~/.cache/wavedriver``."""
    env = os.environ.get("WAVEDRIVER_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "wavedriver"
