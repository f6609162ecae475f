"""The interface every modal controller follows (see :mod:`wavedriver_control.controllers`)."""
from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from wavedriver_sim.errors import InputError, require


class Controller(ABC):
    """Common interface of the modal controllers (see the module docstring)."""

    kind: str = "abstract"

    def __init__(self, n_modes: int):
        require(int(n_modes) == n_modes and n_modes >= 1, f"n_modes must be an integer >= 1, got {n_modes}")
        self._n_modes = int(n_modes)

    @property
    def n_modes(self) -> int:
        return self._n_modes

    def _check(self, measurement: np.ndarray) -> np.ndarray:
        m = np.asarray(measurement, dtype=float)
        if m.shape != (self._n_modes,):
            raise InputError(
                f"measurement must have shape ({self._n_modes},) for this {self.kind} controller "
                f"of {self._n_modes} modes, got shape {m.shape}"
            )
        return m

    @abstractmethod
    def observe(self, measurement: np.ndarray) -> np.ndarray:
        """Command (n_modes,) m to hold, from this frame's residual measurement (n_modes,) m."""

    @abstractmethod
    def reset(self) -> None:
        """Forget all history (commands back to zero)."""

    @property
    @abstractmethod
    def state(self) -> dict:
        """Inspectable parameters and internal states (numpy arrays, SI units)."""


def per_mode(value, n_modes: int, name: str) -> np.ndarray:
    """Broadcast a scalar or (n_modes,) parameter to a float array of shape (n_modes,)."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        return np.full(n_modes, float(arr))
    if arr.shape != (n_modes,):
        raise InputError(f"{name} must be a scalar or have shape ({n_modes},), got shape {arr.shape}")
    return arr.copy()
