"""The version of the WaveDriver code that runs: a hash of its sources (sweep and calibration caches key on it)."""
from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from wavedriver_sim.errors import InputError

CODE_PACKAGES = ("wavedriver_sim", "wavedriver_wfs", "wavedriver_control")
CODE_SUFFIXES = (".py", ".yaml", ".msg")


def _source_files(package: str) -> tuple[Path, list[Path]]:
    """The package's source folder and its code files (Python package + scenarios/), sorted."""
    import importlib.util

    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise InputError(f"package {package} not importable")
    folder = Path(list(spec.submodule_search_locations)[0]).resolve().parent
    files = [p for p in (folder / package).rglob("*") if p.suffix in CODE_SUFFIXES and "__pycache__" not in p.parts]
    files += list((folder / "scenarios").glob("*.yaml"))
    return folder, sorted(files)


@functools.cache
def code_version() -> str:
    """sha256 (16 hex) over the Python sources and scenarios of the three WaveDriver packages.

    Not ``git describe``: the tree a sweep runs is often dirty (uncommitted edits change results
    without changing the commit), and a remote worker may not have a git checkout at all.  The
    packages are installed with --symlink-install, so these files are the code that runs; hashed once
    per process, when first asked, as a file edited later does not change the modules already imported.
    """
    digest = hashlib.sha256()
    for package in CODE_PACKAGES:
        folder, files = _source_files(package)
        for path in files:
            digest.update(f"{package}/{path.relative_to(folder)}\0".encode())
            digest.update(path.read_bytes())
            digest.update(b"\0")
    return digest.hexdigest()[:16]
