"""Files of wavedriver_sim's share directory: the installed copy, else the source tree's."""
from __future__ import annotations

from pathlib import Path

PACKAGE = "wavedriver_sim"


def share_path(*parts: str) -> Path:
    """share/wavedriver_sim/PARTS of the built workspace if it exists there, else the source checkout's."""
    try:
        from ament_index_python.packages import get_package_share_directory
        installed = Path(get_package_share_directory(PACKAGE)).joinpath(*parts)
        if installed.exists():
            return installed
    except Exception:  # not built: running from a source checkout
        pass
    return Path(__file__).resolve().parents[1].joinpath(*parts)
