"""Speed of the disturbance generator at the paper's size: 111 modes x 60 000 subframes
(600 s at 100 Hz), plus frame averaging and the 6000-frame PSD / sigma_n step.

Run:  PYTHONPATH=src/wavedriver_sim OMP_NUM_THREADS=1 python benchmarks/disturbances.py
"""
from __future__ import annotations

import time

import numpy as np

from wavedriver_sim.physics import disturbances, psd


def best_of(fn, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    rng = np.random.default_rng(0)
    n_modes, n_sub, dt = 111, 60000, 0.01
    for form, f0 in (("gui", 2.0), ("gui", 0.0), ("knee", 2.0)):
        t = best_of(lambda: disturbances.generate_modal_series(n_modes, n_sub, dt, 100e-12, f0, -2.0,
                                                                form=form, rng=rng))
        print(f"generate_modal_series {n_modes} x {n_sub} form={form} f0={f0:g}: {t * 1e3:7.1f} ms (best of 5)")
    x = disturbances.generate_modal_series(n_modes, n_sub, dt, 100e-12, 2.0, -2.0, rng=rng)
    t = best_of(lambda: disturbances.frame_average(x, 10))
    print(f"frame_average 60000 -> 6000 frames x {n_modes}:        {t * 1e3:7.1f} ms")
    frames = disturbances.frame_average(x, 10)
    noisy = frames + 20e-12 * rng.standard_normal(frames.shape)
    t = best_of(lambda: psd.noise_sigma(noisy, frames, 0.1))
    print(f"noise_sigma 6000 frames x {n_modes}:                    {t * 1e3:7.1f} ms")


if __name__ == "__main__":
    main()
