"""``wavedriver controllers``: integrator / LQG / NN comparison on the 10 Hz M1 loop (paper Fig. "control").

Writes DIR/controllers.json (each controller's integrated residual in pm and whether it reaches
sigma_10) and DIR/controllers.png (open-loop, noise and closed-loop PSDs, the sigma_10 line and
the shaded region above the 5 Hz loop Nyquist).  Progress goes to stderr.
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np

from wavedriver_sim.atomic_file import save_figure_atomic, write_text_atomic
from wavedriver_sim.errors import require


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="controllers_out", help="output directory (default: %(default)s)")
    parser.add_argument("--modes", type=int, default=4, help="independent modes simulated (default: %(default)s)")
    parser.add_argument("--frames", type=int, default=12_000,
                        help="frames per realisation, >= 6000 (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    parser.add_argument("--f0", type=float, default=2.0, help="input PSD break (Hz, default: %(default)s)")
    parser.add_argument("--alpha", type=float, default=-2.0, help="input PSD exponent (default: %(default)s)")
    parser.add_argument("--wfe-in-pm", type=float, default=100.0,
                        help="input rms over [1/600, 5] Hz (pm, default: %(default)s)")
    parser.add_argument("--mv", type=float, default=-3.0,
                        help="source V magnitude for the noise PSD (default: %(default)s)")
    parser.add_argument("--beta", type=float, default=0.5, help="WFS sensitivity beta (default: %(default)s)")
    parser.add_argument("--latency-ms", type=float, default=1.5, help="total loop latency (ms, default: %(default)s)")
    parser.add_argument("--frame-period", type=float, default=0.1, help="frame period Ts (s, default: %(default)s)")
    parser.add_argument("--no-nn", action="store_true", help="skip the neural-network controllers")
    parser.add_argument("--nn-training", choices=("supervised", "ddpg", "both"), default="supervised",
                        help="NN training scheme (default: %(default)s)")
    parser.add_argument("--nn-hidden", default="256,256", help="hidden layer widths (default: %(default)s)")
    parser.add_argument("--nn-epochs", type=int, default=4, help="epochs per training round (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="also print the JSON report to stdout")


def run(args) -> int:
    from wavedriver_control.studies.controllers import StudyConfig, run_study

    hidden = tuple(int(h) for h in str(args.nn_hidden).split(",") if h.strip())
    require(args.latency_ms >= 0, f"--latency-ms must be >= 0, got {args.latency_ms}")
    cfg = StudyConfig(n_modes=args.modes, n_frames=args.frames, seed=args.seed, wfe_in=args.wfe_in_pm * 1e-12,
                      f0=args.f0, alpha=args.alpha, frame_period=args.frame_period, latency=args.latency_ms * 1e-3,
                      mv=args.mv, beta=args.beta, nn=not args.no_nn, nn_training=args.nn_training,
                      nn_hidden=hidden, nn_epochs=args.nn_epochs)
    os.makedirs(args.out, exist_ok=True)
    report, curves = run_study(cfg, out_dir=args.out)
    png = os.path.join(args.out, "controllers.png")
    plot(report, curves, png)
    report["figure"] = png
    path = os.path.join(args.out, "controllers.json")
    write_text_atomic(path, json.dumps(report, indent=2))
    for name, c in report["controllers"].items():
        r = c["residual_pm"]
        print(f"{name:52s} {'diverged' if r is None else f'{r:7.2f} pm'}"
              f"{'  reaches sigma_10' if c['reaches_sigma10'] else ''}", file=sys.stderr)
    print(f"NN: {report['nn']['status']}", file=sys.stderr)
    print(f"wrote {path} and {png}", file=sys.stderr)
    if args.json:
        print(json.dumps(report, indent=2))
    return 0


def _log_bin(f, p, n_bins=120):
    """Average a PSD in log-spaced frequency bins (display only)."""
    f, p = np.asarray(f)[1:], np.asarray(p)[1:]
    edges = np.logspace(np.log10(f[0]), np.log10(f[-1]), n_bins + 1)
    idx = np.digitize(f, edges) - 1
    fb, pb = [], []
    for i in range(n_bins):
        sel = idx == i
        if np.any(sel):
            fb.append(f[sel].mean())
            pb.append(p[sel].mean())
    return np.array(fb), np.array(pb)


def plot(report: dict, curves: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nyq = report["band_hz"][1]
    fig, ax = plt.subplots(figsize=(8, 5.5))
    for name, (f, p) in curves.items():
        fb, pb = _log_bin(f, p * 1e24)
        r = report["controllers"].get(name, report.get("open_loop") if name == "open loop" else None)
        lab = name if r is None or r.get("residual_pm") is None else f"{name}: {r['residual_pm']:.1f} pm"
        ax.loglog(fb, pb, lw=2.2 if name == "open loop" else 1.4, label=lab,
                  ls=":" if name.startswith("perfect") else "-")
    f_lo = report["band_hz"][0]
    noise = report["noise_psd_pm2_per_hz"]
    ax.loglog([f_lo, nyq], [noise, noise], "k:", lw=1.8,
              label=f"measurement noise ({np.sqrt(noise * (nyq - f_lo)):.1f} pm to {nyq:g} Hz)")
    s10 = report["sigma10_pm"] ** 2 / (nyq - f_lo)
    ax.loglog([f_lo, nyq], [s10, s10], color="navy", lw=2, label=r"$\sigma_{10}$ (flat PSD integrating to 10 pm)")
    ax.axvspan(nyq, ax.get_xlim()[1], color="0.85", zorder=0, label=f"above the {nyq:g} Hz loop Nyquist")
    ax.set_xlabel("temporal frequency (Hz)")
    ax.set_ylabel(r"PSD (pm$^2$/Hz)")
    nn = report["nn"]["status"]
    ax.set_title(f"M1 loop, Ts = {report['config']['frame_period']} s, latency {report['config']['latency'] * 1e3:g} ms"
                 + ("" if nn == "trained" else f"\nNN {nn}"), fontsize=10)
    ax.set_ylim(bottom=1e-4)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=120)
    plt.close(fig)
