"""Progress of a long study on stderr: the ``progress(done, total)`` callbacks of the studies, drawn by tqdm."""
from __future__ import annotations

import sys
from typing import Any


class ProgressBar:
    """A ``progress(done, total)`` callback drawn as one tqdm bar on stderr (closed when done reaches total)."""

    def __init__(self, label: str):
        self.label = label
        self._bar: Any = None

    def __call__(self, done: int, total: int) -> None:
        from tqdm import tqdm

        if self._bar is None:
            self._bar = tqdm(total=total, desc=self.label, file=sys.stderr, dynamic_ncols=True, leave=True)
        self._bar.update(done - self._bar.n)
        if done >= total:
            self._bar.close()
