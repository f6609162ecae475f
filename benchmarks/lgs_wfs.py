"""Speed figures of the LGS WFS models (prints; no assertions).

    PYTHONPATH=src/wavedriver_sim:src/wavedriver_wfs python benchmarks/lgs_wfs.py [--full]

For each sensor on the EAC1-like pupil (segment modes, default sampling): construction +
push-pull calibration time, optical-path subframes per second, the projected time of one
full-length wfs-noise point (6000 frames x 10 subframes + one Poisson draw and two
reconstructions), and the linear-path time. ``--full`` also times real full-length points.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from wavedriver_wfs.sensors.registry import make_sensor
from wavedriver_wfs.studies.noise import StudyConfig, noise_point, pupil_photons, run_noise_study, simulate_noiseless


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="also time full-length (6000 frame) points")
    parser.add_argument("--subframes", type=int, default=2000, help="subframes to time per sensor")
    args = parser.parse_args()
    print(f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}  cores={os.cpu_count()}")
    print(f"{'sensor':8s} {'pixels':>7s} {'calib s':>8s} {'subframes/s':>12s} {'frames/s':>9s} "
          f"{'noise draw s':>12s} {'full point s (proj.)':>21s} {'linear s':>9s}")
    for name in ("zwfs", "pcwfs", "mzwfs"):
        t0 = time.perf_counter()
        sensor = make_sensor(name, "eac1", "segments")
        _ = sensor.reconstructor
        t_cal = time.perf_counter() - t0
        coeffs = np.random.default_rng(0).normal(0, 100e-12, (args.subframes, sensor.n_modes))
        t0 = time.perf_counter()
        sensor.images(coeffs)
        rate = args.subframes / (time.perf_counter() - t0)
        short = StudyConfig(frames=600, path="linear")
        run = simulate_noiseless(sensor, short)
        t0 = time.perf_counter()
        noise_point(sensor, run, pupil_photons(sensor, 0.0), np.random.default_rng(1))
        t_noise = (time.perf_counter() - t0) * 10  # 600 -> 6000 frames
        t0 = time.perf_counter()
        run_noise_study(sensor, 0.0, StudyConfig(path="linear"))
        t_lin = time.perf_counter() - t0
        projected = t_cal + 60000 / rate + t_noise
        print(f"{name:8s} {sensor.n_pixels:7d} {t_cal:8.2f} {rate:12.0f} {rate / 10:9.1f} {t_noise:12.2f} "
              f"{projected:21.1f} {t_lin:9.2f}")
        if args.full:
            t0 = time.perf_counter()
            pt = run_noise_study(make_sensor(name, "eac1", "segments"), 0.0, StudyConfig())
            print(f"  full optical point: {time.perf_counter() - t0:.1f} s, "
                  f"sigma_n = {pt.sigma_n * 1e12:.3f} pm at mV=0")


if __name__ == "__main__":
    main()
