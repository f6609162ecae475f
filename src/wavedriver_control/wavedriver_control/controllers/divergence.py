"""A loop's divergence flag, from what it measures (no ROS).

The loop nodes report ``diverging`` in their diagnostics: the rms of the loop's measured residual over the
frames since the previous check is more than :data:`FACTOR` times the lowest such window rms since the run
began, or is not finite.  A stable loop settles at its closed-loop residual and stays near that window's
level (a run-time gain change moves it by a factor of order one); an unstable one grows without bound, and so
does the residual of a saturated mirror that lets a drift run away: both are flagged.  The flag follows the
residual (it clears when a gain set back brings the residual down again); windows with no frames (the graph
waiting) keep the previous verdict.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

FACTOR = 10.0  # 20 dB above the best window the loop has reached
FLOOR_M = 1e-15  # rms below this (1 fm) counts as this: a loop measuring exact zeros is not diverging


@dataclass
class DivergenceWatch:
    """Keeps a loop's measurements per frame (:meth:`add`: by reference, no numpy call on the lockstep's path) and
    judges each window (:meth:`check`)."""

    factor: float = FACTOR
    _window: list = field(default_factory=list)
    best: float = math.inf  # lowest window rms so far, m
    last: float = math.nan  # rms of the last window checked, m
    diverging: bool = False

    def add(self, measured: np.ndarray) -> None:
        """One loop frame's measurement (m, per mode); not copied, so not to be changed in place afterwards."""
        self._window.append(measured)

    def check(self) -> bool:
        """Close the window: the verdict (also in :attr:`diverging`) and a new window."""
        window, self._window = self._window, []
        if not window:
            return self.diverging
        with np.errstate(over="ignore", invalid="ignore"):
            m = np.array(window, dtype=float)
            mean_sq = float(np.mean(m * m))
        rms = math.sqrt(mean_sq) if math.isfinite(mean_sq) else math.inf
        self.last = rms
        if not math.isfinite(rms):
            self.diverging = True
            return True
        self.best = min(self.best, max(rms, FLOOR_M))
        self.diverging = max(rms, FLOOR_M) > self.factor * self.best
        return self.diverging
