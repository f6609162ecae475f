"""The paper's methods figure: one mode's reconstructed time series with and without photon
noise (left) and the temporal PSDs of the signal and of the noise with log-log fits (right).

Inputs in m and s; the figure is labelled in pm (pm rms, pm^2/Hz).  Uses the Agg backend.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wavedriver_sim.atomic_file import save_figure_atomic
from wavedriver_sim.errors import require
from wavedriver_sim.physics import psd as P
from wavedriver_sim.physics.conventions import BAND_MIN_HZ

PM = 1e12


@dataclass(frozen=True)
class MethodsSummary:
    """Numbers drawn on the figure, for the chosen mode (band [f_min, f_max])."""

    sigma_s_m: float  # sqrt(band integral of the noiseless signal PSD)
    sigma_n_m: float  # sqrt(band integral of the (noisy - noiseless) PSD)
    signal_fit: tuple[float, float]  # (slope, intercept) of log10 PSD [m^2/Hz] vs log10 f [Hz]
    noise_fit: tuple[float, float]


def plot_methods_figure(noiseless, noisy, dt: float, path, *, mode: int = 0,
                        f_min: float = BAND_MIN_HZ, f_max: float | None = None) -> MethodsSummary:
    """Draw the methods figure for ``mode`` of (n_frames, n_modes) series to ``path`` (PNG)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clean = np.asarray(noiseless, dtype=float)
    dirty = np.asarray(noisy, dtype=float)
    require(clean.shape == dirty.shape, f"noiseless {clean.shape} and noisy {dirty.shape} must have the same shape")
    if clean.ndim == 1:
        clean, dirty = clean[:, None], dirty[:, None]
    require(0 <= mode < clean.shape[1], f"mode must be in [0, {clean.shape[1] - 1}], got {mode}")
    s, n = clean[:, mode], dirty[:, mode] - clean[:, mode]
    f, ps = P.one_sided_psd(s, dt)
    _, pn = P.one_sided_psd(n, dt)
    f_max = 0.5 / dt if f_max is None else f_max
    summary = MethodsSummary(sigma_s_m=float(np.sqrt(P.band_integral(f, ps, f_min, f_max))),
                             sigma_n_m=float(np.sqrt(P.band_integral(f, pn, f_min, f_max))),
                             signal_fit=P.loglog_fit(f, ps, f_min, f_max), noise_fit=P.loglog_fit(f, pn, f_min, f_max))

    t = np.arange(s.size) * dt
    fig, (ax_t, ax_f) = plt.subplots(1, 2, figsize=(11, 4.2))
    ax_t.plot(t, (s + n) * PM, color="tab:orange", lw=0.6, label="with photon noise")
    ax_t.plot(t, s * PM, color="tab:blue", lw=1.0, label="without photon noise")
    ax_t.set_xlabel("time [s]")
    ax_t.set_ylabel(f"mode {mode} coefficient [pm rms]")
    ax_t.legend(loc="upper right", fontsize=8)
    band = (f >= f_min * (1 - 1e-9)) & (f <= f_max * (1 + 1e-9)) & (f > 0)
    fb = f[band]
    for spec, fit, color, label in ((ps, summary.signal_fit, "tab:blue", "signal"),
                                    (pn, summary.noise_fit, "tab:orange", "noise")):
        ax_f.loglog(fb, spec[band] * PM**2, color=color, lw=0.8, label=f"{label} PSD")
        ax_f.loglog(fb, 10 ** fit[1] * fb ** fit[0] * PM**2, color=color, ls="--", lw=1.2,
                    label=f"{label} fit, slope {fit[0]:.2f}")
    ax_f.set_xlabel("temporal frequency [Hz]")
    ax_f.set_ylabel("PSD [pm$^2$/Hz]")
    ax_f.set_title(f"$\\sigma_s$ = {summary.sigma_s_m * PM:.1f} pm rms, "
                   f"$\\sigma_n$ = {summary.sigma_n_m * PM:.1f} pm rms", fontsize=10)
    ax_f.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=120)  # creates the directory
    plt.close(fig)
    return summary
