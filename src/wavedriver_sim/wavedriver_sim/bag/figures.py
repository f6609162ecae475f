"""The figures of a run's analysis (matplotlib, Agg; no ROS): what ``analyze`` writes and the report embeds.

- ``psd_<loop>.png``: one column per mode group (segments; tip/tilt/focus) and a narrow one for the global piston
  (left out of the segment figures), each with the log-binned closed- and open-loop PSDs and their 90 % bands
  (:func:`wavedriver_sim.physics.psd.log_binned_psd`; the raw periodograms are in summary.json), the sensor's
  noise floor (its sigma_n as a flat PSD) and sigma_10 as a flat PSD, labelled with their values; below, the
  closed-loop WFE integrated from f_min against sigma_10.  The band-integrated figures in the titles are the
  analysis' (the binning keeps them).
- ``etf_<loop>.png``: the loop's measured error transfer function per group (closed/open, binned, with its band)
  beside its model (:mod:`wavedriver_sim.bag.etf`), the 0 dB bandwidth and the peak amplification marked, measured
  and modelled.
- ``timeseries.png``: per-frame rms over each group's modes; ``summary.png``: closed, open and sigma_n per loop.

Every figure is in pm (pm^2/Hz, pm rms) and dB at this edge; legends sit below the axes, never over the data.
"""
from __future__ import annotations

import io
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from wavedriver_sim.atomic_file import replace_atomically
from wavedriver_sim.bag.analysis import PM2, Analysis, LoopResult, cumulative_wfe, flat_level
from wavedriver_sim.bag.etf import Etf
from wavedriver_sim.physics.conventions import SIGMA_10_M, SIGMA_10_PM

GROUP_COLOURS = {"all": "black", "segment": "tab:blue", "ttf": "tab:orange", "global_piston": "0.45"}
GROUP_TITLES = {"all": "all modes", "segment": "segment modes", "ttf": "tip/tilt/focus", "global_piston":
                "global piston (left out)"}
SENSOR_OF_LOOP = {"hbdm": {"segment": "lgs_wfs", "ttf": "pl_wfs"}, "m1_metrology": {"segment": "m1_metrology"},
                  "pl_ttf": {"ttf": "pl_wfs"}}
DPI = 110


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def NullFormatter():  # noqa: N802 (matplotlib's class, imported where a figure is made)
    from matplotlib.ticker import NullFormatter as formatter
    return formatter()


def _shown_groups(lp: LoopResult) -> list[str]:
    return [g for g in lp.groups if g != "all"] or ["all"]


def _db(x) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return 10.0 * np.log10(np.asarray(x, dtype=float))


def psd_figure(result: Analysis, name: str):
    """The PSD figure of loop ``name`` (see the module docstring); returns the matplotlib Figure."""
    plt = _pyplot()
    lp = result.loops[name]
    groups = _shown_groups(lp)
    columns: list[tuple[str, Any]] = [(g, lp.groups[g]) for g in groups]
    if lp.global_piston is not None:
        columns.append(("global_piston", lp.global_piston))
    widths = [1.0 if g != "global_piston" else 0.55 for g, _ in columns]
    width = 4.6 * sum(widths) + 1.2
    fig, axes = plt.subplots(2, len(columns), figsize=(width, 7.4), squeeze=False, sharex=True,
                             gridspec_kw={"width_ratios": widths, "height_ratios": [2.2, 1.0]})
    fig.subplots_adjust(left=1.0 / width, right=1 - 0.15 / width, top=0.89, bottom=0.15, wspace=0.22, hspace=0.07)
    sigma10 = PM2 * flat_level(SIGMA_10_M, lp.band)
    handles: dict[str, Any] = {}
    for col, (g, gr) in enumerate(columns):
        ax, axc = axes[0, col], axes[1, col]
        c = GROUP_COLOURS.get(g, "black")
        cb, ob = gr.binned(lp.band)
        for b, style, kind in ((ob, "--", "open loop"), (cb, "-", "closed loop")):
            ax.fill_between(b.f, PM2 * b.lower, PM2 * b.upper, color=c, alpha=0.18 if kind == "closed loop" else 0.1,
                            lw=0, step=None)
            (line,) = ax.loglog(b.f, PM2 * b.psd, style, color=c, lw=1.4 if kind == "closed loop" else 1.0,
                                marker="." if kind == "closed loop" else None, ms=3)
            handles.setdefault(f"{kind} (binned, {int(100 * b.confidence)} % band shaded)",
                               plt.Line2D([], [], color="0.2", ls=style, lw=1.2))
        level_lines = [(sigma10, "0.35", ":", f"sigma_10 = {SIGMA_10_PM:g} pm as a flat PSD "
                        f"({sigma10:.3g} pm$^2$/Hz)")]
        sensor = SENSOR_OF_LOOP.get(name, {}).get(g)
        se = result.sensors.get(sensor) if sensor else None
        if se is not None and abs(se.rate_hz / lp.rate_hz - 1.0) > 1e-9:  # a slower sensor: not a floor of this series
            se = None
        sigma = se.groups.get(g) if se is not None else None
        if se is not None and sigma is not None and g != "global_piston":
            level = PM2 * flat_level(sigma, lp.band)
            level_lines.append((level, "tab:green", "-.", f"{se.topic} noise floor: sigma_n = {1e12 * sigma:.3g} pm "
                                f"({level:.3g} pm$^2$/Hz)"))
        for i, (level, colour, ls, label) in enumerate(level_lines):
            ax.axhline(level, color=colour, ls=ls, lw=1.0)
            ax.annotate(label, xy=(0.01, level), xycoords=("axes fraction", "data"), fontsize=6.5, color=colour,
                        va="bottom" if i == 0 else "top", ha="left")
        ax.set_title(f"{GROUP_TITLES.get(g, g)} ({gr.n_modes} mode{'s' if gr.n_modes != 1 else ''})\n"
                     f"closed {1e12 * gr.closed_wfe:.3g} pm, open {1e12 * gr.open_wfe:.3g} pm rms"
                     + (" per mode" if gr.n_modes > 1 else ""), fontsize=8.5)
        positive = np.concatenate([PM2 * cb.lower, PM2 * ob.upper])
        positive = positive[np.isfinite(positive) & (positive > 0)]
        if positive.size:
            lo = min(positive.min() / 3, *(lvl / 10 for lvl, *_ in level_lines))  # room for the labels under them
            ax.set_ylim(lo, 3 * positive.max())
        ax.grid(True, which="major", alpha=0.3)
        f = gr.f
        sel = (f >= lp.band.f_min * (1 - 1e-9)) & (f > 0)
        axc.semilogx(f[sel], 1e12 * cumulative_wfe(f, gr.closed_psd, lp.band.f_min)[sel], color=c, lw=1.2)
        axc.axhline(SIGMA_10_PM, color="0.35", ls=":", lw=1.0)
        axc.set_ylim(0, None)
        axc.grid(True, which="major", alpha=0.3)
        axc.set_xlabel("frequency (Hz)")
        axc.xaxis.set_minor_formatter(NullFormatter())
        if col == 0:
            ax.set_ylabel("mode-averaged PSD (pm$^2$/Hz)")
            axc.set_ylabel("closed-loop WFE from f_min\n(pm rms per mode)")
    handles["closed-loop WFE integrated from f_min (lower row); dotted: sigma_10"] = plt.Line2D([], [], color="0.2")
    fig.suptitle(textwrap.fill(f"loop {name}, {lp.rate_hz:g} Hz: {lp.closed_topic} (closed) vs {lp.open_topic} "
                               f"(open), {lp.band.f_min:.3g}-{lp.band.f_max:.3g} Hz", int(15 * width)), fontsize=9)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=3 if width > 11 else 1, fontsize=7,
               frameon=False)
    return fig


def _hz(x: float | None) -> str:
    return "none" if x is None else f"{x:.3g} Hz"


def _mark_bandwidth(ax, f: float | None, colour: str, ls: str) -> None:
    if f is not None:
        ax.axvline(f, color=colour, ls=ls, lw=0.9)


def etf_figure(etfs: list[Etf], name: str):
    """The ETF figure of loop ``name``: one panel per ETF (mode group); returns the matplotlib Figure."""
    plt = _pyplot()
    width = max(5.6 * len(etfs) + 0.6, 8.0)
    fig, axes = plt.subplots(1, len(etfs), figsize=(width, 5.8), squeeze=False)
    fig.subplots_adjust(left=0.65 / width, right=1 - 0.15 / width, top=0.86, bottom=0.26, wspace=0.2)
    handles: dict[str, Any] = {}
    for ax, e in zip(axes[0], etfs):
        m = e.measured
        c = GROUP_COLOURS.get(e.group, "black")
        ax.fill_between(m.f, _db(m.lower), _db(m.upper), color=c, alpha=0.2, lw=0)
        ax.semilogx(m.f, _db(m.ratio), "o-", color=c, ms=3, lw=1.0)
        handles[f"measured closed/open (binned, {int(100 * m.confidence)} % band shaded)"] = plt.Line2D(
            [], [], color="0.2", marker="o", ms=3)
        for i, (label, r) in enumerate(e.extra.items()):
            ax.semilogx(r.f, _db(r.ratio), "s--", color="0.5", ms=2.5, lw=0.8)
            handles[f"measured: {label}"] = plt.Line2D([], [], color="0.5", marker="s", ms=2.5, ls="--")
        if e.model is not None and e.model_f is not None:
            ax.semilogx(e.model_f, _db(e.model), "-", color="black", lw=1.3)
            handles[f"model |1/(1+L)|$^2$ ({e.form} form)"] = plt.Line2D([], [], color="black", lw=1.3)
            if e.model_binned is not None:
                ax.semilogx(m.f, _db(e.model_binned), "x", color="tab:red", ms=4)
                handles["model as measured (binned over the open-loop PSD" + (", + sensor noise)" if e.noise_psd
                                                                               else ")")] = \
                    plt.Line2D([], [], color="tab:red", marker="x", ls="")
        ax.axhline(0.0, color="0.4", lw=0.8)
        mb, (mlo, mhi), pb = e.measured_bandwidth_hz, e.measured_bandwidth_band_hz, e.model_bandwidth_hz
        if mlo is not None and mhi is not None:
            ax.axvspan(mlo, mhi, color=c, alpha=0.12, lw=0)
        _mark_bandwidth(ax, mb, c, "--")
        _mark_bandwidth(ax, pb, "black", ":")
        handles["0 dB bandwidth: measured (dashed, its band shaded), model (dotted)"] = plt.Line2D(
            [], [], color="0.3", ls="--")
        lines = []
        band = " (its band: not resolved)" if mlo is None or mhi is None else f" [{mlo:.3g}, {mhi:.3g}]"
        lines.append(f"0 dB: measured {_hz(mb)}{band}, model {_hz(pb)}")
        for label, peak, marker, colour in (("measured", e.measured_peak, "^", c), ("model", e.model_peak, "v",
                                                                                       "black")):
            if peak is not None and peak[1] > 0:
                ax.plot(peak[0], 10 * np.log10(peak[1]), marker, color=colour, ms=7, mfc="none", mew=1.3)
                lines.append(f"peak {label}: {10 * np.log10(peak[1]):+.2f} dB at {peak[0]:.3g} Hz")
        handles["peak amplification: measured (^), model (v)"] = plt.Line2D([], [], color="0.3", marker="^", ls="",
                                                                            mfc="none")
        if e.within_band is not None:
            lines.append(f"model inside the band in {100 * e.within_band:.0f} % of {m.f.size} bins")
        td = e.time_domain or {}
        if td.get("loop_mismatch") is not None:
            lines.append(f"time domain: model reproduces the closed loop to {td['loop_mismatch']:.1e} rms")
        ax.text(0.02, 0.98, "\n".join(lines), transform=ax.transAxes, va="top", ha="left", fontsize=7,
                bbox={"boxstyle": "round", "fc": "white", "ec": "0.8", "alpha": 0.85})
        ctrl = e.controller
        sub = "no model (gain/leak not in the bag)" if ctrl is None else (
            f"{ctrl.rate_hz:g} Hz, tau {1e3 * ctrl.latency_s:.3g} ms, gain {ctrl.gain:.4g}, leak {ctrl.leak:.4g}"
            if ctrl.gain is not None and ctrl.leak is not None else f"{ctrl.kind}: no model")
        if e.model is None and ctrl is not None and ctrl.gain is not None:
            sub += "; no loop model installed"
        ax.set_title(f"{e.title}\n{GROUP_TITLES.get(e.group, e.group)}, {e.n_modes} modes; {sub}", fontsize=8)
        ax.set_xlabel("frequency (Hz)")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_ylabel("closed / open PSD (dB)")
        ax.grid(True, which="major", alpha=0.3)
        finite = _db(np.r_[m.ratio, m.lower, m.upper])
        finite = finite[np.isfinite(finite)]
        if finite.size:
            ax.set_ylim(max(finite.min() - 5, -80), max(finite.max() + 8, 8))
    fig.suptitle(f"loop {name}: error transfer function, measured vs model", fontsize=9.5)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=2, fontsize=7, frameon=False)
    return fig


def timeseries_figure(result: Analysis):
    plt = _pyplot()
    height = 2.7 * len(result.loops) + 0.6
    fig, axes = plt.subplots(len(result.loops), 1, figsize=(9, height), squeeze=False)
    fig.subplots_adjust(left=0.08, right=0.83, top=1 - 0.3 / height, bottom=0.5 / height, hspace=0.45)
    for ax, (name, lp) in zip(axes[:, 0], result.loops.items()):
        for g in _shown_groups(lp):
            c = GROUP_COLOURS.get(g)
            ax.plot(lp.time, 1e12 * lp.open_rms[g], color=c, lw=0.5, alpha=0.35, label=f"{g} open")
            ax.plot(lp.time, 1e12 * lp.closed_rms[g], color=c, lw=0.8, label=f"{g} closed")
        ax.set_title(f"loop {name}: per-frame rms over modes", fontsize=9)
        ax.set_ylabel("pm rms")
        ax.legend(fontsize=7, ncol=4, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    axes[-1, 0].set_xlabel("simulated time (s)")
    return fig


def summary_figure(result: Analysis):
    plt = _pyplot()
    labels = list(result.loops)
    bars = {"open loop": [1e12 * lp.open_wfe for lp in result.loops.values()],
            "closed loop": [1e12 * lp.closed_wfe for lp in result.loops.values()],
            "sigma_n": [np.nan if lp.sigma_n is None else 1e12 * lp.sigma_n for lp in result.loops.values()]}
    fig, ax = plt.subplots(figsize=(7.5, 4))
    fig.subplots_adjust(left=0.11, right=0.74, top=0.95, bottom=0.1)
    x = np.arange(len(labels))
    for i, (kind, vals) in enumerate(bars.items()):
        ax.bar(x + (i - 1) * 0.27, vals, width=0.27, label=kind)
    ax.axhline(SIGMA_10_PM, color="red", ls="--", label=f"sigma_10 = {SIGMA_10_PM:g} pm")
    ax.set_xticks(x, labels)
    ax.set_yscale("log")
    ax.set_ylabel("WFE, pm rms per mode (all the loop's modes)")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return fig


def etfs_by_loop(result: Analysis) -> dict[str, list[Etf]]:
    out: dict[str, list[Etf]] = {}
    for e in result.etfs.values():
        out.setdefault(e.loop, []).append(e)
    return out


def figures(result: Analysis):
    """(file name, figure) of every figure of the analysis, in the report's order: ETFs, PSDs, time series,
    summary.  Each figure is made when the iterator reaches it (close it after use)."""
    for name, etfs in etfs_by_loop(result).items():
        yield f"etf_{name}.png", etf_figure(etfs, name)
    for name in result.loops:
        yield f"psd_{name}.png", psd_figure(result, name)
    if result.loops:
        yield "timeseries.png", timeseries_figure(result)
        yield "summary.png", summary_figure(result)


def render_figures(result: Analysis) -> dict[str, bytes]:
    """Every figure of the analysis as PNG bytes, by file name (rendered once: the files and the report share them)."""
    plt = _pyplot()
    out = {}
    for name, fig in figures(result):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=DPI)
        plt.close(fig)
        out[name] = buf.getvalue()
    return out


def write_figures(pngs: dict[str, bytes], out: Path) -> list[Path]:
    """The rendered figures (:func:`render_figures`) as files in ``out``, each written atomically; their paths."""
    paths = []
    for name, data in pngs.items():
        paths.append(out / name)

        def write(tmp: Path, data: bytes = data) -> None:
            tmp.write_bytes(data)
        replace_atomically(paths[-1], write)
    return paths
