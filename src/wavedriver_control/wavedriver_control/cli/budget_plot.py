"""Three-panel figure of a 1D budget result (the reference GUI's layout).

(1) open-loop dynamic, noise and total PSDs and the closed-loop PSD (pm^2/Hz) with the ETF
|H_rej|^2 on a twin axis and the 0 dB bandwidth marked; (2) output WFE over the gain x leak grid,
excluded pairs blank; (3) Nyquist diagram of H_ol for +f and -f with the unit circle, the -1
point and the 2.5 gain-margin / 45 deg phase-margin guides (for ``refine`` also the exact discrete
loop L(exp(2 pi i f Ts)) whose margins it reports).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from wavedriver_control.model.budget import (
    GAIN_MARGIN_MIN,
    PHASE_MARGIN_MIN_DEG,
    BudgetResult,
    discrete_loop,
    open_loop_tf,
    rejection_tf,
    total_psd,
)
from wavedriver_sim.atomic_file import save_figure_atomic

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

_C_OL, _C_CL, _C_ETF, _C_NYQ = "#3b528b", "#21918c", "#5ec962", "#440154"


@dataclass
class Panels:
    """Axes of the figure: PSD panel and its ETF twin, grid panel and colour bar, Nyquist panel."""

    psd: Axes
    etf: Axes
    grid: Axes
    cbar: Axes
    nyquist: Axes


def make_panels(fig: Figure, bottom: float = 0.12, top: float = 0.86) -> Panels:
    """Create the five axes in a row on ``fig`` between ``bottom`` and ``top`` (figure fraction)."""
    h = top - bottom
    psd = fig.add_axes((0.05, bottom, 0.23, h))
    etf = psd.twinx()
    grid = fig.add_axes((0.42, bottom, 0.2, h))
    cbar = fig.add_axes((0.625, bottom, 0.01, h))
    nyquist = fig.add_axes((0.725, bottom, 0.265, h))
    return Panels(psd, etf, grid, cbar, nyquist)


def title_text(result: BudgetResult) -> str:
    """Figure title: output WFE (pm rms, rounded as the reference GUI) or the no-controller message."""
    if not result.stable:
        return "no stable controller"
    return f"output WFE = {result.output_wfe_pm:.0f} pm rms  ({result.output_wfe_pm:.2f}, {result.optimizer})"


def draw_budget(panels: Panels, result: BudgetResult) -> None:
    """Clear and redraw all panels for ``result``."""
    for ax in (panels.psd, panels.etf, panels.grid, panels.cbar, panels.nyquist):
        ax.cla()
    p = result.params
    f, p_in, p_n = total_psd(p)
    ax = panels.psd
    ax.loglog(f, p_in, color=_C_OL, ls=":", label="OL dynamic")
    ax.loglog(f, p_n, color=_C_OL, ls="--", label="OL noise")
    ax.loglog(f, p_in + p_n, color=_C_OL, ls="-", label="OL")
    ax.set_xlabel("temporal frequency [Hz]")
    ax.set_ylabel("PSD [pm$^2$/Hz]")
    panels.etf.yaxis.tick_right()
    panels.etf.yaxis.set_label_position("right")
    panels.etf.patch.set_visible(False)
    panels.etf.set_yscale("log")
    if result.gain is not None and result.leak is not None:  # a stable controller was found
        etf = np.abs(rejection_tf(f, p.ts, p.tau, result.gain, result.leak)) ** 2
        ax.loglog(f, (p_in + p_n) * etf, color=_C_CL, ls="-.", label="CL")
        panels.etf.loglog(f, etf, color=_C_ETF, label="ETF")
        bw = "n/a" if result.bandwidth_hz is None else f"{result.bandwidth_hz:.2f} Hz"
        if result.bandwidth_hz is not None:
            ax.axvline(result.bandwidth_hz, color=_C_ETF, lw=1)
        panels.etf.set_ylabel(f"optimal ETF |H$_{{rej}}$|$^2$\ngain={result.gain:.2f}, leak={result.leak:.4f}, "
                              f"BW={bw}", fontsize=9)
    lines = [ln for ln in ax.get_lines() + panels.etf.get_lines() if not str(ln.get_label()).startswith("_")]
    ax.legend(lines, [str(ln.get_label()) for ln in lines], loc="lower left", ncol=2, fontsize=8)
    ax.set_title(f"input {p.wfe_in_pm:g} pm, f$_0$={p.f0:g} Hz, $\\alpha$={p.alpha:g}, m$_V$={p.mv:g}, "
                 f"$\\beta$={p.beta:g}", fontsize=9)

    _draw_grid(panels, result)
    _draw_nyquist(panels.nyquist, result)
    panels.psd.figure.suptitle(title_text(result), fontsize=14)


def _draw_grid(panels: Panels, result: BudgetResult) -> None:
    ax = panels.grid
    x = np.log10(1.0 - result.leaks)
    wfe = np.ma.masked_invalid(result.wfe_grid_pm)
    if wfe.count() == 0:
        ax.text(0.5, 0.5, "no stable pair", ha="center", va="center", transform=ax.transAxes)
        panels.cbar.set_axis_off()
    else:
        mesh = ax.pcolormesh(_edges(x), _edges(result.gains), wfe, cmap="viridis", shading="flat")
        panels.psd.figure.colorbar(mesh, cax=panels.cbar, label="output WFE [pm rms]")
        panels.cbar.set_axis_on()
    if result.gain is not None and result.leak is not None:
        ax.plot(np.log10(1.0 - result.leak), result.gain, marker="*", color="red", ms=12, ls="none")
    ax.set_xlabel("log$_{10}$(1 - leak)")
    ax.set_ylabel("gain")
    crit = "grid rule" if result.optimizer == "grid" else "exact discrete loop"
    ax.set_title(f"{result.stable_pairs} stable pairs ({crit}); blank = excluded", fontsize=9)


def _edges(centres: np.ndarray) -> np.ndarray:
    mid = (centres[1:] + centres[:-1]) / 2.0
    return np.r_[2 * centres[0] - mid[0], mid, 2 * centres[-1] - mid[-1]]


def _draw_nyquist(ax: Axes, result: BudgetResult) -> None:
    t = np.linspace(-np.pi, np.pi, 400)
    ax.plot(np.cos(t), np.sin(t), color="k", ls=":", lw=1)
    ax.axvline(-1.0 / GAIN_MARGIN_MIN, color=_C_OL, ls="--", label=f"$\\Delta$g={GAIN_MARGIN_MIN:g}")
    r = np.array([0.0, 2.0])
    ang = np.radians(180.0 - PHASE_MARGIN_MIN_DEG)
    ax.plot(r * np.cos(ang), r * np.sin(ang), color=_C_CL, ls="--",
            label=f"$\\Delta\\phi$={PHASE_MARGIN_MIN_DEG:g}$^\\circ$")
    ax.plot(r * np.cos(ang), -r * np.sin(ang), color=_C_CL, ls="--")
    ax.plot([-1.0], [0.0], "o", color=_C_ETF, label="-1 point")
    p = result.params
    if result.gain is not None and result.leak is not None:
        f = total_psd(p)[0]
        h = open_loop_tf(f, p.ts, p.tau, result.gain, result.leak)
        hn = open_loop_tf(-f, p.ts, p.tau, result.gain, result.leak)
        ax.plot(h.real, h.imag, color=_C_NYQ, label="H$_{OL}$")
        ax.plot(hn.real, hn.imag, color=_C_NYQ)
        if result.optimizer != "grid":
            z = np.exp(2j * np.pi * f * p.ts)
            hd = np.asarray(discrete_loop(p.ts, p.tau, result.gain, result.leak)(z))
            ax.plot(hd.real, hd.imag, color="tab:red", ls="--", lw=1, label="exact L(z)")
            ax.plot(hd.real, -hd.imag, color="tab:red", ls="--", lw=1)
        gm = "inf" if result.gain_margin is None or not np.isfinite(result.gain_margin) else f"{result.gain_margin:.1f}"
        ax.set_title(f"$\\Delta$g={gm}, $\\Delta\\phi$={result.phase_margin_deg:.1f}$^\\circ$"
                     + ("" if result.optimizer == "grid" else " (exact loop)"), fontsize=11)
    ax.set_xlim(-1.1, 1.1)
    ax.set_ylim(-1.1, 1.1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_anchor("E")
    ax.set_xlabel("Real{H$_{OL}$}")
    ax.set_ylabel("Imaginary{H$_{OL}$}")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.7, ncol=2)


def save_budget_figure(result: BudgetResult, path: str) -> None:
    """Write the three panels of ``result`` to a PNG file (Agg, no display needed)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(16, 5.5), dpi=100)
    draw_budget(make_panels(fig), result)
    save_figure_atomic(fig, path)
