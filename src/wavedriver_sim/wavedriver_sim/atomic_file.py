"""Files written whole or not at all: a temporary file beside the target, then ``os.replace``.

A reader (another process sharing a cache, a user's script, a study killed and run again) sees the
old file or the new one, never half of one.  The temporary (:func:`temporary_path`: hidden, and not
ending in the target's suffix, so globs for the targets skip it) is removed if the write fails.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


def temporary_path(path: str | os.PathLike) -> Path:
    """Where this process writes ``path`` before moving it into place: ``.<name>.tmp<pid>`` beside it."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


def replace_atomically(path: str | os.PathLike, write: Callable[[Path], object]) -> None:
    """Call ``write(tmp)`` for :func:`temporary_path` (its directory created), then move it onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """``path.write_text(text)`` (UTF-8), atomically."""
    replace_atomically(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def save_figure_atomic(fig, path: str | os.PathLike, **savefig_kwargs) -> None:
    """``fig.savefig(path, **savefig_kwargs)`` (a matplotlib Figure), atomically; the format from the suffix."""
    path = Path(path)
    savefig_kwargs.setdefault("format", path.suffix.lstrip(".") or None)
    replace_atomically(path, lambda tmp: fig.savefig(tmp, **savefig_kwargs))
