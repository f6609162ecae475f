"""Convergence and cost of the lantern transfer matrices: coupled-mode levels against the BPM (issue 31).

    PYTHONPATH=src/wavedriver_sim:src/wavedriver_wfs:src/wavedriver_control OMP_NUM_THREADS=1 \\
        python benchmarks/lantern_convergence.py [--levels cm,cm-fine,bpm,bpm-fine] [--presets ...] [--json OUT]

For every preset and each of the paper's five wavelengths, with each numerics level (computed once, then read
from the transfer-matrix cache, $WAVEDRIVER_CACHE):
* the transfer matrix: port power reaching guided MM-end modes, flat-wavefront port throughput at f/5.656, the
  centre port's LP02-LP01 relative phase (what sets the single-wavelength focus response), |dT|/|T| against
  the finest coupled-mode level (a common phase per port removed) and the compute time (wall and CPU, one core);
* the headline figures (linearised photon noise, 6000 frames of 0.1 s, tip/tilt/focus mean, to 5 Hz): the
  single-wavelength achromatic sigma_n at mV 9 (condition number beside it), the broadband PL (the band summed
  in the ports) at mV 9, the dispersed PL at mV 3 and the mV where it reaches 10 pm, for detected and incident
  flux; and their relative change between the two finest coupled-mode levels (the convergence criterion: 5 %).
``--parameters``: also vary one coupled-mode parameter at a time at 545 nm (pitch, modes, stations, Magnus step,
window).
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from wavedriver_wfs.lantern import make_sensor
from wavedriver_wfs.lantern.geometry import PAPER_WAVELENGTHS
from wavedriver_wfs.lantern.presets import PRESETS, lantern_geometry
from wavedriver_wfs.lantern.sensor import PhotonicLanternSensor
from wavedriver_wfs.lantern.transfer import BPMNumerics, CoupledModeNumerics, cached_meta, transfer_matrix
from wavedriver_wfs.studies.trade_pl import linearised_sigma, refined_numerics

FRAMES = 6000
LEVELS = {"cm-coarse": CoupledModeNumerics(pitch=1.4e-6, core_pitch=0.35e-6, n_modes=30, n_stations=6),
          "cm": CoupledModeNumerics(), "cm-fine": CoupledModeNumerics().refined(),
          "bpm": BPMNumerics(), "bpm-fine": refined_numerics(BPMNumerics())}
PARAMETERS = {"pitch 1.4/0.35 um": {"pitch": 1.4e-6, "core_pitch": 0.35e-6},
              "pitch 0.7/0.18 um": {"pitch": 0.7e-6, "core_pitch": 0.18e-6, "max_pitch": 4.2e-6},
              "4 stations": {"n_stations": 4}, "16 stations": {"n_stations": 16},
              "24 modes": {"n_modes": 24}, "60 modes": {"n_modes": 60},
              "Magnus step 5 um": {"substep": 5e-6}, "window 4 radii": {"window": 4.0}}


def _sigma(sensor, mv: float) -> dict:
    row = linearised_sigma(sensor, mv, FRAMES)
    return {"sigma_n_pm": row["sigma_n_pm"], "per_mode_pm": row["per_mode_pm"],
            "condition_number": row["condition_number"]}


def transfer_record(preset: str, wavelength: float, numerics, cache) -> dict:
    """Transfer matrix diagnostics at one wavelength (m), computing it if not cached (timed)."""
    g = lantern_geometry(preset)
    wall, cpu = time.perf_counter(), time.process_time()
    tm = transfer_matrix(g, wavelength, numerics, cache, progress=True)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    meta = cached_meta(g, wavelength, numerics, cache) or {}
    names = tm.mode_names
    m = tm.matrix
    phase = float(np.angle(m[0, names.index("LP02")] / m[0, 0])) if "LP02" in names else None
    return {"matrix": m, "port_power_guided": np.sum(abs(m) ** 2, axis=1).tolist(), "centre_dphi_lp02_lp01": phase,
            "wall_s": meta.get("wall_time_s", wall if wall > 1 else None),
            "cpu_s": meta.get("cpu_time_s", cpu if cpu > 1 else None)}


def figures(preset: str, numerics, cache, flux: str) -> dict:
    g = lantern_geometry(preset)
    kw = dict(geometry=g, preset=preset, numerics=numerics, cache_dir=cache, flux=flux)
    out: dict = {"by_wavelength": {}}
    for wl in PAPER_WAVELENGTHS:
        s = PhotonicLanternSensor("pl-achromatic", (wl,), **kw)
        out["by_wavelength"][f"{wl * 1e9:.2f}"] = _sigma(s, 9.0) | {"port_throughput": s.port_throughput}
    out["broadband_mv9"] = _sigma(make_sensor("pl-broadband", **kw), 9.0)
    d = make_sensor("pl-dispersed", **kw)
    out["dispersed_mv3"] = _sigma(d, 3.0)
    sig = out["dispersed_mv3"]["sigma_n_pm"]
    out["dispersed_mv_at_10pm"] = None if sig is None else 3.0 + 5 * math.log10(10.0 / sig)  # sigma ~ 10^(mV/5)
    return out


def _rel(a, b):
    return None if a is None or b is None else abs(a - b) / abs(b)


def _aligned_diff(a: np.ndarray, b: np.ndarray) -> float:
    phase = np.angle(np.sum(np.conj(b) * a, axis=1, keepdims=True))
    return float(np.linalg.norm(a * np.exp(-1j * phase) - b) / np.linalg.norm(b))


def _fmt(x, spec=".1f"):
    return "-" if x is None else format(x, spec)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels", default="cm,cm-fine,bpm,bpm-fine", help=f"comma list of {', '.join(LEVELS)}")
    parser.add_argument("--presets", default=",".join(PRESETS))
    parser.add_argument("--cache-dir", default=None)
    parser.add_argument("--parameters", action="store_true", help="one-parameter variations at 545 nm")
    parser.add_argument("--json", default=None, help="write the full result here")
    args = parser.parse_args()
    levels = [x for x in args.levels.split(",") if x]
    cm_levels = [x for x in levels if x.startswith("cm")]
    result: dict = {"levels": {k: repr(LEVELS[k]) for k in levels}, "presets": {}}
    for preset in args.presets.split(","):
        rec: dict = {"transfer": {}, "figures": {}}
        for level in levels:
            rec["transfer"][level] = {f"{wl * 1e9:.2f}": transfer_record(preset, wl, LEVELS[level], args.cache_dir)
                                      for wl in PAPER_WAVELENGTHS}
            rec["figures"][level] = {flux: figures(preset, LEVELS[level], args.cache_dir, flux)
                                     for flux in ("detected", "incident")}
        ref = cm_levels[-1] if cm_levels else levels[-1]
        for level in levels:
            for wl, row in rec["transfer"][level].items():
                row["dT_vs_" + ref] = _aligned_diff(row["matrix"], rec["transfer"][ref][wl]["matrix"])
        if args.parameters:
            rec["parameters_545"] = {}
            for label, change in PARAMETERS.items():
                num = CoupledModeNumerics(**change)
                wl = PAPER_WAVELENGTHS[2]
                t = transfer_record(preset, wl, num, args.cache_dir)
                s = {flux: _sigma(PhotonicLanternSensor("pl-achromatic", (wl,), geometry=lantern_geometry(preset),
                                                        preset=preset, numerics=num, cache_dir=args.cache_dir,
                                                        flux=flux), 9.0) for flux in ("detected", "incident")}
                rec["parameters_545"][label] = {
                    "dT_vs_cm": _aligned_diff(t["matrix"], rec["transfer"]["cm"]["545.00"]["matrix"])
                    if "cm" in levels else None,
                    "centre_dphi_lp02_lp01": t["centre_dphi_lp02_lp01"], "cpu_s": t["cpu_s"], **s}
        result["presets"][preset] = rec
        _print(preset, rec, levels, cm_levels, ref)
    if args.json:
        def clean(o):
            if isinstance(o, dict):
                return {k: clean(v) for k, v in o.items() if k != "matrix"}
            return o
        with open(args.json, "w") as f:
            json.dump(clean(result), f, indent=1)
    return 0


def _print(preset: str, rec: dict, levels: list[str], cm_levels: list[str], ref: str) -> None:
    print(f"\n## {preset}")
    print("transfer matrices: level, wavelength nm: port power guided | centre LP02-LP01 phase (rad) | "
          f"|dT|/|T| vs {ref} | CPU s")
    for level in levels:
        for wl, row in rec["transfer"][level].items():
            print(f"  {level:9s} {wl}: {np.round(row['port_power_guided'], 4)} | "
                  f"{_fmt(row['centre_dphi_lp02_lp01'], '+.4f')} | {row['dT_vs_' + ref]:.4f} | "
                  f"{_fmt(row['cpu_s'], '.0f')}")
    for flux in ("detected", "incident"):
        print(f"figures ({flux} flux), pm; achromatic mV 9 by wavelength [condition number], broadband mV 9, "
              "dispersed mV 3, dispersed mV at 10 pm")
        for level in levels:
            f = rec["figures"][level][flux]
            by = "  ".join(f"{wl}: {_fmt(r['sigma_n_pm'])} [{_fmt(r['condition_number'], '.3g')}]"
                           for wl, r in f["by_wavelength"].items())
            print(f"  {level:9s} {by} | broadband {_fmt(f['broadband_mv9']['sigma_n_pm'])} | dispersed mV3 "
                  f"{_fmt(f['dispersed_mv3']['sigma_n_pm'], '.2f')} | mV10 {_fmt(f['dispersed_mv_at_10pm'], '.2f')}")
        if len(cm_levels) >= 2:
            a, b = (rec["figures"][x][flux] for x in cm_levels[-2:])
            ch = {wl: _rel(a["by_wavelength"][wl]["sigma_n_pm"], b["by_wavelength"][wl]["sigma_n_pm"])
                  for wl in a["by_wavelength"]}
            ma, mb = a["dispersed_mv_at_10pm"], b["dispersed_mv_at_10pm"]
            print(f"  change {cm_levels[-2]} -> {cm_levels[-1]}: "
                  + "  ".join(f"{wl}: {_fmt(None if v is None else 100 * v)} %" for wl, v in ch.items())
                  + f" | broadband {_fmt(_pct(a['broadband_mv9'], b['broadband_mv9']))} % | dispersed mV3 "
                  f"{_fmt(_pct(a['dispersed_mv3'], b['dispersed_mv3']))} % | mV10 "
                  f"{_fmt(None if ma is None or mb is None else ma - mb, '+.3f')} mag")
    for label, row in rec.get("parameters_545", {}).items():
        print(f"  545 nm {label:20s}: |dT|/|T| vs cm {_fmt(row['dT_vs_cm'], '.4f')}, phase "
              f"{_fmt(row['centre_dphi_lp02_lp01'], '+.4f')}, achromatic detected "
              f"{_fmt(row['detected']['sigma_n_pm'])} pm, incident {_fmt(row['incident']['sigma_n_pm'])} pm")


def _pct(a: dict, b: dict):
    r = _rel(a["sigma_n_pm"], b["sigma_n_pm"])
    return None if r is None else 100 * r


if __name__ == "__main__":
    raise SystemExit(main())
