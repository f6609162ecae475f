"""CPU cost of the nodes' /diagnostics, in process: what they add to each lockstep frame and to each report.

Usage (inside ``source tools/env.sh``): python benchmarks/diagnostics.py [--frames-per-report 500] [--ms-per-frame 2.0]

The per-frame part repeats, for one base frame of the default scenario, the calls the nodes make for their
reports (the telescope, the LGS spacecraft, the LGS WFS, the HBDM loop; the M1 loop every 10th frame): progress
marks and vectors kept by reference.  The per-report part reduces ``--frames-per-report`` frames of 114-mode
vectors as the nodes do (divergence windows, sigma_n, stroke) and encodes every node's DiagnosticArray (the
recorder's with one status per recorded topic).  With the lockstep's ``--ms-per-frame`` (benchmarks/graph.py
prints it) the script prints the share of the graph's wall time both take: an estimate free of the machine's
speed drifts, which an ABBA run of the graph cannot resolve below about 5 % on a busy 2-core machine.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from wavedriver_control.controllers.divergence import DivergenceWatch
from wavedriver_sim.graph import diagnostics

N_MODES, N_SEG = 114, 111


def per_frame_us(n: int = 20000) -> float:
    """Microseconds the nodes' diagnostics calls add to one base frame (the reports' bookkeeping only)."""
    rng = np.random.default_rng(1)
    vectors = [rng.standard_normal(N_MODES) for _ in range(8)]
    progress = [diagnostics.Progress() for _ in range(5)]
    noise_seg, noise_ttf = diagnostics.NoiseSoFar(), diagnostics.NoiseSoFar()
    watch_seg, watch_m1, strokes, commands = DivergenceWatch(), DivergenceWatch(), diagnostics.Pending(), \
        diagnostics.Pending()
    reporting = True
    t0 = time.perf_counter()
    for k in range(n):
        stamp = (k + 1) * 10_000_000
        progress[0].handled(k, stamp)  # telescope
        progress[1].handled(k, round((k + 1) * 1e9 / 100.0))  # lgs_spacecraft
        progress[2].handled(k, stamp)  # lgs_wfs
        if reporting:
            noise_seg.add(vectors[0], vectors[1])
            noise_ttf.add(vectors[2], vectors[3])
        progress[3].handled(k, stamp)  # hbdm_loop
        if reporting:
            watch_seg.add(vectors[4][:N_SEG])
            strokes.add(vectors[5])
        if k % 10 == 9:  # m1_metrology_loop
            progress[4].handled(k // 10, stamp)
            if reporting:
                watch_m1.add(vectors[6])
                commands.add(vectors[7])
        if k % 500 == 499:  # keep the lists short, as the reports do
            for pending in (noise_seg.pending, noise_ttf.pending, strokes, commands):
                pending.items.clear()
            watch_seg._window.clear()
            watch_m1._window.clear()
    return (time.perf_counter() - t0) / n * 1e6


def per_report_ms(frames: int, n: int = 20) -> float:
    """Milliseconds one round of reports costs (every node once): reductions and CDR encoding."""
    rng = np.random.default_rng(2)
    vectors = [rng.standard_normal(N_MODES) * 1e-11 for _ in range(frames)]
    common = diagnostics.common_values("active", diagnostics.Progress(5, 60_000_000),
                                       {"rate_sim_hz": 100.0, "rate_wall_hz": 500.0, "real_time_factor": 5.0},
                                       60_000_000, 100.0)
    total = 0.0
    for _ in range(n):
        noise_seg, noise_ttf = diagnostics.NoiseSoFar(), diagnostics.NoiseSoFar()
        watch_seg, watch_ttf, strokes = DivergenceWatch(), DivergenceWatch(), diagnostics.Pending()
        for v in vectors:
            noise_seg.add(v[:N_SEG], v[:N_SEG] * 0.9)
            noise_ttf.add(v[N_SEG:], v[N_SEG:] * 0.9)
            watch_seg.add(v[:N_SEG])
            strokes.add(v[:N_SEG])
        watch_ttf.add(vectors[0][N_SEG:])
        t0 = time.perf_counter()
        figures = [noise_seg.rms, noise_ttf.rms, watch_seg.check(), watch_ttf.check()]
        x = strokes.take()[0]
        figures += [float(np.sqrt(np.mean(x**2))), float(np.max(np.abs(x)))]
        statuses = [diagnostics.Status(name, "/", diagnostics.OK, "active, frame 5, 5.0x real time",
                                       common + [(f"value_{i}", figures[i % len(figures)]) for i in range(n_own)])
                    for name, n_own in (("telescope", 3), ("lgs_spacecraft", 3), ("lgs_wfs", 5), ("pl_wfs", 4),
                                        ("m1_metrology_loop", 7), ("hbdm_loop", 15), ("recorder", 6))]
        recorder_topics = [diagnostics.Status(f"recorder: /topic_{i}", "/", diagnostics.OK, "12 of 6000 messages",
                                              [("messages", 12), ("bytes", 12345), ("expected", 6000),
                                               ("expected_now", 12), ("behind", 0)]) for i in range(16)]
        for status in statuses[:-1]:
            diagnostics.encode(60_000_000, [status])
        diagnostics.encode(60_000_000, [statuses[-1], *recorder_topics])
        total += time.perf_counter() - t0
    return total / n * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames-per-report", type=int, default=500,
                        help="base frames between two reports (the real-time factor x 100 Hz x the period)")
    parser.add_argument("--ms-per-frame", type=float, default=2.0, help="the lockstep's ms per frame")
    args = parser.parse_args()
    per_report_ms(args.frames_per_report, n=3)  # rosbags builds its serialisers on first use
    frame_us = per_frame_us()
    report_ms = per_report_ms(args.frames_per_report)
    wall_ms = args.frames_per_report * args.ms_per_frame  # between two reports
    share = (frame_us * 1e-3 * args.frames_per_report + report_ms) / wall_ms
    print(f"per frame {frame_us:.2f} us; per round of reports {report_ms:.2f} ms ({args.frames_per_report} frames "
          f"each); at {args.ms_per_frame:g} ms per lockstep frame: {100 * share:.2f} % of the graph's wall time")


if __name__ == "__main__":
    main()
