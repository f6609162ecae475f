"""Photonic-lantern speed (and numerical convergence) figures.

    PYTHONPATH=src/wavedriver_sim:src/wavedriver_wfs:src/wavedriver_control OMP_NUM_THREADS=1 \
        python benchmarks/lantern.py [--trade] [--convergence]

Prints: the BPM wall time for one wavelength (cold, temporary cache), the cached-transfer sensor frame rate
(achromatic and dispersed), optionally the full ``trade pl`` time cold (empty cache) and warm, and optionally
how the central-wavelength response changes when the BPM step or pixel is halved/doubled.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from wavedriver_wfs.lantern import make_sensor
from wavedriver_wfs.lantern.geometry import CENTRAL_WAVELENGTH, LanternGeometry
from wavedriver_wfs.lantern.transfer import BPMNumerics, compute_transfer_matrix

REPO = Path(__file__).resolve().parents[1]


def bpm_time(numerics: BPMNumerics) -> float:
    t0 = time.perf_counter()
    compute_transfer_matrix(LanternGeometry(), CENTRAL_WAVELENGTH, numerics)
    return time.perf_counter() - t0


def frame_rate(name: str, cache: str, n: int = 20000) -> float:
    sensor = make_sensor(name, cache_dir=cache, progress=True)
    coeffs = np.random.default_rng(0).normal(0, 100e-12, (n, 3))
    t0 = time.perf_counter()
    sensor.images(coeffs)
    return n / (time.perf_counter() - t0)


def trade_time(cache: str, out: str) -> float:
    env_path = ":".join(str(REPO / "src" / p) for p in ("wavedriver_sim", "wavedriver_wfs", "wavedriver_control"))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "wavedriver_sim.cli", "trade", "pl", "--out", out, "--cache-dir", cache],
                   check=True, env={"PYTHONPATH": env_path, "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"},
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def convergence() -> None:
    base = BPMNumerics()
    variants = {"step 1 um": BPMNumerics(step=1e-6),
                "pixel 0.6 um (grid 240)": BPMNumerics(grid_size=240, pixel=0.6e-6)}
    ref = compute_transfer_matrix(LanternGeometry(), CENTRAL_WAVELENGTH, base).matrix
    for label, num in variants.items():
        m = compute_transfer_matrix(LanternGeometry(), CENTRAL_WAVELENGTH, num).matrix
        # a common phase per port (row) does not change port fluxes: align it before comparing
        phase = np.angle(np.sum(np.conj(ref) * m, axis=1, keepdims=True))
        rel = np.linalg.norm(m * np.exp(-1j * phase) - ref) / np.linalg.norm(ref)
        p_ref, p = np.sum(abs(ref) ** 2, 1), np.sum(abs(m) ** 2, 1)
        print(f"convergence  {label:26s} |dT|/|T| (per-port phase removed) = {rel:.3f}; "
              f"port power into guided modes {p.round(4)} (default {p_ref.round(4)})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trade", action="store_true", help="also time the full trade pl, cold and warm")
    parser.add_argument("--convergence", action="store_true", help="also compare BPM numerics at 545 nm")
    parser.add_argument("--cache-dir", default=None, help="warm cache for the frame-rate figures (default: temp)")
    args = parser.parse_args()
    print(f"BPM, one wavelength (4 ports batched, 288^2 grid, 5000 steps): {bpm_time(BPMNumerics()):.1f} s")
    with tempfile.TemporaryDirectory() as tmp:
        cache = args.cache_dir or tmp
        for name in ("pl-achromatic", "pl-dispersed"):
            print(f"{name:13s} cached-transfer frame rate: {frame_rate(name, cache):.0f} frames/s")
        if args.trade:
            with tempfile.TemporaryDirectory() as cold, tempfile.TemporaryDirectory() as out:
                print(f"trade pl cold (empty cache): {trade_time(cold, out):.0f} s")
                print(f"trade pl warm:               {trade_time(cold, out):.0f} s")
    if args.convergence:
        convergence()
    return 0


if __name__ == "__main__":
    sys.exit(main())
