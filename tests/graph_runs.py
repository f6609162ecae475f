"""Helpers for the graph tests: run ``./wavedriver launch`` in a subprocess and read its bag."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from conftest import REPO
from wavedriver_sim.bag.read import read_bag
from wavedriver_sim.physics.psd import band_integral, one_sided_psd

LAUNCH = [sys.executable, "-m", "wavedriver_sim.cli", "launch"]
# The lantern's BPM is not needed to test the graph: the ZWFS NGS sensor stands in (fast to build).
FAST_NGS = ["--set", "pl_wfs.wfs=zwfs", "--set", "pl_wfs.zwfs_pixels_per_pupil=8"]


def launch(env, bag: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*LAUNCH, *args, "--bag", str(bag)], env=env, capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def start(env, bag: Path, *args: str, preexec_fn=None) -> subprocess.Popen:
    return subprocess.Popen([*LAUNCH, *args, "--bag", str(bag)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO, preexec_fn=preexec_fn)


def band_rms(values: np.ndarray, rate_hz: float) -> float:
    """Mode-averaged rms (m) of a (frames, modes) series between 1/600 Hz (or 1/T) and Nyquist."""
    f, psd = one_sided_psd(values, 1.0 / rate_hz)
    f_min = max(1.0 / 600.0, f[1])
    return float(np.sqrt(np.mean(band_integral(f, psd, f_min, rate_hz / 2))))


__all__ = ["FAST_NGS", "band_rms", "launch", "read_bag", "start"]
