"""Files written whole or not at all: a temporary file beside the target, then ``os.replace``.

A reader (another process sharing a cache, a user's script, a study killed and run again) sees the
old file or the new one, never half of one.  The temporary, ``.<name>.tmp<pid>`` or the ``tmp_name``
given, is removed if the write fails.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


def replace_atomically(path: str | os.PathLike, write: Callable[[Path], object], tmp_name: str | None = None) -> None:
    """Call ``write(tmp)`` for a temporary file in ``path``'s directory (created), then move it onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(tmp_name or f".{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """``path.write_text(text)`` (UTF-8), atomically."""
    replace_atomically(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
