"""Static wavefront error present in every simulation (paper: 1 nm rms, -2 power law, 0-10 cycles/pupil).

The screen is a sum of Fourier modes exp(2 pi i k.x / D) over the integer spatial frequencies
0 < |k| <= ``max_cycles`` cycles per pupil, with complex Gaussian amplitudes whose variance
follows the power-law PSD |k|**power_law (so the PSD of the screen, not its amplitude, has
slope ``power_law``). Its real part, piston-removed over the pupil, is scaled to ``rms`` m.
"""
from __future__ import annotations

import numpy as np

from wavedriver_sim.errors import require
from wavedriver_wfs.sensors.pupils import Pupil

STATIC_WFE_RMS = 1e-9  # m
STATIC_MAX_CYCLES = 10.0  # cycles per pupil
STATIC_POWER_LAW = -2.0
STATIC_SEED = 2025


def make_static_wfe(pupil: Pupil, rms: float = STATIC_WFE_RMS, max_cycles: float = STATIC_MAX_CYCLES,
                    power_law: float = STATIC_POWER_LAW, seed: int = STATIC_SEED) -> np.ndarray:
    """Static OPD map (n_grid,) in m: ``rms`` over the pupil, zero mean, zero outside."""
    require(rms >= 0, f"static WFE rms must be >= 0 m, got {rms}")
    require(max_cycles >= 1, f"static WFE max_cycles must be >= 1 cycle/pupil, got {max_cycles}")
    if rms == 0:
        return np.zeros(pupil.grid.size)
    rng = np.random.default_rng(seed)
    n = int(np.floor(max_cycles))
    kx, ky = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1))
    k = np.hypot(kx, ky)
    keep = (k > 0) & (k <= max_cycles)
    kx, ky, k = kx[keep], ky[keep], k[keep]
    amp = np.sqrt(k**power_law) * (rng.standard_normal(k.size) + 1j * rng.standard_normal(k.size))
    x, y = pupil.grid.x / pupil.diameter, pupil.grid.y / pupil.diameter
    screen = np.real(np.exp(2j * np.pi * (np.outer(x, kx) + np.outer(y, ky))) @ amp)
    inside = pupil.inside
    screen = np.where(inside, screen - screen[inside].mean(), 0.0)
    return screen * rms / np.sqrt(np.mean(screen[inside] ** 2))
