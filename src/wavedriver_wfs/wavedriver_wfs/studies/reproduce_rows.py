"""This package's rows of ``wavedriver reproduce``: the LGS WFS trade and the photonic lantern vs the ZWFS.

Declared under the entry-point group ``wavedriver.reproduce``; see :mod:`wavedriver_sim.batch.reproduce`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from wavedriver_sim.batch.reproduce import Row, Study, StudyRun, absolute, number, relative

PAPER_LGS_SIGMA10_MV = -3.0   # "a LGS (mV <~ -3) is needed to reach sigma_10" (trade figure caption)
PAPER_LOW_ORDER_PM = 25.0     # low-order ZWFS, 15 Zernikes, mV 3
LGS_QUICK = ["--frames", "1000", "--seeds", "5"]
PL_QUICK = ["--frames", "1000", "--coarse"]
PL_PRESET = "paper-literal"  # the rows' first-principles geometry; the few-mode preset is in the details


def _lgs_commands(out: Path, quick: bool) -> list[list[str]]:
    return [["trade", "lgs-wfs", "--out", str(out), "--serial", "--photometry", "paper-1d",
             *(LGS_QUICK if quick else [])]]


def _crossing(case: dict[str, Any]) -> float | None:
    return number(case.get("mv_at_sigma10"))


def _lgs_rows(run: StudyRun) -> list[Row]:
    doc = run.file_json("trade_lgs_wfs.json")
    cmd = run.command_text()
    sweep = {key: case["curves"]["first-principles"] for key, case in doc["magnitude_sweep"].items()}
    paper_1d = {key: case["curves"]["paper-1d"] for key, case in doc["magnitude_sweep"].items()}
    eac1 = {key.split("/")[0]: _crossing(case) for key, case in sweep.items() if key.endswith("/eac1")}
    ranked = sorted((k for k in eac1 if eac1[k] is not None), key=lambda k: -eac1[k])  # type: ignore[operator]
    ranking = " > ".join(f"{k.upper()} ({eac1[k]:+.1f})" for k in ranked)
    zwfs = sweep["zwfs/eac1"]
    zwfs_mv = _crossing(zwfs)
    ideal_mv = _ideal_crossing(zwfs)
    floor = "" if ideal_mv is None else (
        f"; the ideal sensor's Cramer-Rao floor already reaches sigma_10 at mV {ideal_mv:+.1f}")
    eac3_mv = _crossing(sweep["zwfs/eac3"])
    low = doc["low_order_check"]["by_photometry"]["first-principles"]
    return [
        Row("lgs-wfs-ranking", "most sensitive LGS WFS on the 111 EAC1 segment modes (mV reaching sigma_10)",
            "ZWFS most sensitive", f"{ranking}", "",
            "ranked by the magnitude where each sensor's sigma_n per mode reaches sigma_10", cmd,
            agrees=bool(ranked) and ranked[0] == "zwfs", details={"mv_at_sigma10": eac1}),
        Row("lgs-wfs-sigma10-mv", "mV where the ZWFS reaches sigma_10 per segment mode (EAC1)",
            PAPER_LGS_SIGMA10_MV, zwfs_mv, "mag",
            f"first-principles photon count and full-pupil-normalised modes{floor}",
            cmd, paper_text="<~ -3", tolerance=absolute(1.0),
            ours_paper_convention=_crossing(paper_1d["zwfs/eac1"]),
            convention="paper-1d photometry: photons per frame from the 1D model's 8 pm^2/Hz at mV -3",
            details={"mv_at_sigma10_total": zwfs.get("mv_at_sigma10_total"),
                     "mv_at_sigma10_segment_normalised": zwfs.get("mv_at_sigma10_segment_normalised"),
                     "ratio_to_ideal_median": zwfs.get("ratio_to_ideal_median")}),
        Row("eac1-vs-eac3", "EAC1 minus EAC3 (ZWFS): mV reaching sigma_10", 0.0,
            None if zwfs_mv is None or eac3_mv is None else zwfs_mv - eac3_mv, "mag",
            "hexagonal (111 modes) against keystone (102 modes) segments; the paper calls the difference negligible",
            cmd, paper_text="negligible", tolerance=absolute(0.5), details={"eac1": zwfs_mv, "eac3": eac3_mv}),
        Row("lowres-zwfs-15z", "low-order ZWFS, 15 px across the pupil, mV 3, first 15 Zernikes: sigma_n",
            PAPER_LOW_ORDER_PM, number(low["sigma_n_pm"]), "pm",
            "ours is per mode; the paper's 25 pm matches the modes summed in quadrature", cmd,
            tolerance=relative(0.15), ours_paper_convention=number(low["sigma_n_total_pm"]),
            convention="15 modes summed in quadrature",
            details={"ideal_limit_pm": low.get("ideal_limit_pm"), "photons_per_frame": low.get("photons_per_frame")}),
    ]


def _ideal_crossing(case: dict[str, Any]) -> float | None:
    """mV where the Cramer-Rao floor reaches sigma_10, if the study reports it."""
    return number(case.get("ideal_mv_at_sigma10"))


def _pl_commands(out: Path, quick: bool) -> list[list[str]]:
    """Both lantern presets with the port loss kept, then the literal geometry with the paper's incident flux."""
    extra = PL_QUICK if quick else []
    return [["trade", "pl", "--out", str(out / "detected"), "--serial", *extra],
            ["trade", "pl", "--out", str(out / "incident"), "--serial", "--flux", "incident",
             "--lantern", PL_PRESET, *extra]]


def _pl_rows(run: StudyRun) -> list[Row]:
    from wavedriver_wfs.studies.trade_pl import PAPER as PAPER_PL  # hcipy and the lantern: only where the rows are made

    doc, incident_doc = run.file_json("detected/trade_pl.json"), run.file_json("incident/trade_pl.json")
    cmd = run.command_text()
    literal = doc["presets"][PL_PRESET]
    comp, inc = literal["comparison"], incident_doc["presets"][PL_PRESET]["comparison"]
    few = doc["presets"].get("few-mode", {}).get("comparison", {})
    loop, inc_loop = literal["loop_rate"], incident_doc["presets"][PL_PRESET]["loop_rate"]
    conv = doc["convergence"][PL_PRESET]
    band_conv = conv.get("by_sensor", {}).get("pl-broadband", {})
    spread = ", ".join(f"{k} nm {_fmt(v)}" for k, v in comp["pl-achromatic_by_wavelength_sigma_n_mv9_pm"].items())
    f = doc["f_number"]
    where = f"the table's geometry read literally ({literal['multimode_diameter_um']:.2f} um multimode end), f/{f:g}"
    flux = "incident flux: each wavelength image normalised to its share of the photons entering the lantern"
    method = doc.get("lantern_method", "bpm")
    conditioned = _convergence_text(conv, method, doc.get("lantern_numerics_level", "default"))
    few_text = (f"; few-mode lantern (5.1 um end): {_fmt(few.get('pl-dispersed_mv_at_sigma10'))}" if few else "")
    return [
        Row("pl-dispersed-sigma10-mv", "mV where the dispersed PL reaches sigma_10 on tip/tilt/focus",
            PAPER_PL["dispersed_mv_at_sigma10"], number(comp["pl-dispersed_mv_at_sigma10"]), "mag",
            f"{where}, port loss kept{few_text}", cmd, tolerance=absolute(0.5),
            ours_paper_convention=number(inc["pl-dispersed_mv_at_sigma10"]), convention=flux,
            details={"few-mode": few.get("pl-dispersed_mv_at_sigma10"),
                     "at_sensitivity_optimum": {k: v for k, v in comp.items() if k.startswith("pl-dispersed@")}}),
        Row("zwfs-3px-sigma10-mv", "mV where the 3 px achromatic ZWFS reaches sigma_10 on tip/tilt/focus",
            PAPER_PL["zwfs_mv_at_sigma10"], number(comp["zwfs_mv_at_sigma10"]), "mag",
            _zwfs_reason(doc, PAPER_PL["zwfs_sigma_n_mv3_pm"]), cmd, tolerance=absolute(0.5),
            ours_paper_convention=_coarsest(doc, "mv_at_sigma10"),
            convention=f"the optics simulated on the coarsest grid of the scan "
                       f"({_coarsest(doc, 'sim_pixels_per_pupil')} px across the pupil) before the 3 px detector",
            details={"sampling_scan_mv3": doc["zwfs"].get("sampling_scan_mv3")}),
        Row("pl-zwfs-mv3", "sigma_n per mode at mV 3: dispersed PL (the 3 px ZWFS in the reason)",
            PAPER_PL["pl_sigma_n_mv3_pm"], number(comp["pl-dispersed_sigma_n_mv3_pm"]), "pm",
            f"{where}, port loss kept; ZWFS ours {_fmt(comp['zwfs_sigma_n_mv3_pm'])} pm, paper "
            f"~{PAPER_PL['zwfs_sigma_n_mv3_pm']:g} pm", cmd,
            paper_text=f"<~ {PAPER_PL['pl_sigma_n_mv3_pm']:g} pm (ZWFS ~{PAPER_PL['zwfs_sigma_n_mv3_pm']:g})",
            tolerance=relative(0.25), ours_paper_convention=number(inc["pl-dispersed_sigma_n_mv3_pm"]),
            convention=flux, details={"zwfs_pm": comp["zwfs_sigma_n_mv3_pm"]}),
        Row("pl-achromatic-mv9", "achromatic PL at mV 9: sigma_n per mode on tip/tilt/focus integrated to 5 Hz",
            PAPER_PL["achromatic_sigma_n_mv9_pm"], number(comp["pl-achromatic_sigma_n_mv9_pm"]), "pm",
            f"{where}, 545 nm as the paper, {method} transfer matrices, port loss kept ({conditioned}); per mode "
            f"{_fmts(loop.get('per_mode_pm'))} pm; each wavelength alone (linearised, pm): {spread}; "
            f"the band summed in the ports (undispersed broadband PL): {_band_text(comp)}; the dispersed PL at "
            f"mV 9: {_fmt(comp.get('pl-dispersed_sigma_n_mv9_pm'))} pm", cmd, tolerance=relative(0.25),
            ours_paper_convention=number(inc["pl-achromatic_sigma_n_mv9_pm"]), convention=flux,
            details={"convergence": conv, "convergence_table": convergence_table(doc),
                     "per_mode_pm": loop.get("per_mode_pm"),
                     "by_wavelength_pm": comp["pl-achromatic_by_wavelength_sigma_n_mv9_pm"],
                     "by_wavelength_incident_pm": inc["pl-achromatic_by_wavelength_sigma_n_mv9_pm"],
                     "broadband_pm": comp.get("pl-broadband_sigma_n_mv9_pm"),
                     "broadband_per_mode_pm": comp.get("pl-broadband_per_mode_mv9_pm"),
                     "broadband_modes_sensed": comp.get("pl-broadband_modes_sensed"),
                     "broadband_incident_pm": inc.get("pl-broadband_sigma_n_mv9_pm"),
                     "broadband_convergence": band_conv,
                     "dispersed_mv9_pm": comp.get("pl-dispersed_sigma_n_mv9_pm"),
                     "dispersed_mv9_incident_pm": inc.get("pl-dispersed_sigma_n_mv9_pm")}),
        Row("pl-loop-rate-limits", "faint-star (mV 9) loop limit: the band where the noise reaches sigma_10",
            PAPER_PL["loop_f10_hz"], number(loop["f10_hz"]), "Hz",
            f"derived from the mV 9 row: (10 pm / sigma_n)^2 x {_fmt(loop['nyquist_hz'])} Hz with the fitted "
            f"white-noise level (sigma_n {_fmt(loop['sigma_n_to_nyquist_pm'])} pm; 16-84 % over "
            f"{loop['draws']} noise realisations {_fmt(loop['f10_spread_hz'][0])}-"
            f"{_fmt(loop['f10_spread_hz'][1])} Hz); frame rate {_fmt(loop['max_frame_rate_hz'])} Hz, 0 dB bandwidth "
            f"{_fmt(loop['max_0dB_bandwidth_hz'])} Hz (paper {PAPER_PL['loop_frame_rate_hz']:g} / "
            f"{PAPER_PL['loop_bandwidth_hz']:g} Hz), so it differs from the paper exactly as the mV 9 row does "
            f"({conditioned.split(':')[0]})", cmd,
            paper_text=f"{PAPER_PL['loop_f10_hz']:g} / {PAPER_PL['loop_frame_rate_hz']:g} / "
                       f"{PAPER_PL['loop_bandwidth_hz']:g} Hz",
            tolerance=relative(0.25),
            ours_paper_convention=number(inc_loop["f10_hz"]), convention=flux,
            details={"f10_spread_hz": loop["f10_spread_hz"], "draws": loop["draws"],
                     "f10_cumulative_crossing_hz": loop["f10_cumulative_crossing_hz"],
                     "sigma_n_to_nyquist_pm": loop["sigma_n_to_nyquist_pm"]}),
        _headline_row(doc, cmd),
        Row("pl-nonlinearity", "noiseless reconstruction error of the dispersed PL over the open-loop series",
            PAPER_PL["nonlinearity_rmse_pm"], number(comp["nonlinearity_rmse_pm"]["pl-dispersed"]), "pm",
            f"set by the simulation's resolution, as the paper says; the achromatic PL gives "
            f"{_fmt(comp['nonlinearity_rmse_pm'].get('pl-achromatic'))} pm", cmd,
            tolerance=relative(0.5), details={"by_sensor": comp["nonlinearity_rmse_pm"]}),
    ]


def _zwfs_reason(doc: dict, paper_mv3_pm: float) -> str:
    """The cause of the 3 px ZWFS gap, from the study's scan of the optics' sampling (detector fixed)."""
    scan = doc["zwfs"].get("sampling_scan_mv3") or []
    if not scan:
        return "3 detector pixels across the pupil (a 48 px simulation binned), 545 nm"
    by = ", ".join(f"{r['sim_pixels_per_pupil']} px {_fmt(r['sigma_n_pm'])} pm" for r in scan)
    finest, coarsest = scan[-1], scan[0]
    return (f"the optics' sampling: the same 3 px detector at mV 3 gives {by} (linearised photon noise), converged "
            f"at mV {_fmt(finest['mv_at_sigma10'])}; only coarse optics approach the paper: "
            f"{coarsest['sim_pixels_per_pupil']} px gives {_fmt(coarsest['sigma_n_pm'])} pm (mV "
            f"{_fmt(coarsest['mv_at_sigma10'])}) against its ~{paper_mv3_pm:g} pm")


def _coarsest(doc: dict, key: str) -> Any:
    scan = doc["zwfs"].get("sampling_scan_mv3") or []
    return number(scan[0][key]) if scan else None


def convergence_table(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Every lantern figure the trade checked, default against refined numerics (the report's convergence table):
    preset, figure, default and refined value (pm), relative change, condition number, verdict."""
    out = []
    for preset, conv in doc["convergence"].items():
        checks = [(f"achromatic, 545 nm, mV {_fmt(conv['mv'])}", conv)]
        checks += [(name + (f", mV {_fmt(c['mv'])}" if "mv" in c else ""), c)
                   for name, c in conv.get("by_sensor", {}).items()]
        checks += [(f"achromatic, {wl} nm alone", c) for wl, c in conv.get("per_wavelength", {}).items()]
        for label, c in checks:
            verdict = ("converged" if c.get("converged") else
                       "not sensed" if c.get("rel_diff") is None else "unconverged")
            out.append({"preset": preset, "figure": label, "default_pm": c.get("default_pm"),
                        "refined_pm": c.get("fine_pm"), "rel_change": c.get("rel_diff"),
                        "condition_number": c.get("condition_number"), "verdict": verdict})
    return out


STATEMENT_TEXT = {"single_mode_ports": "single-mode ports", "throughput_optimum": "f/5.656 the throughput optimum",
                  "senses_tip_tilt_focus": "tip/tilt/focus sensed at 545 nm without crosstalk",
                  "mode_count": "as many MM-end modes as ports"}


def _statement_text(name: str, st: dict[str, Any]) -> str:
    """One statement's verdict with the number that decides it."""
    if name == "throughput_optimum":
        num = (f"{_fmt(st['throughput_at_f_number'])} at f/{st['f_number']:g}, maximum {_fmt(st['max_throughput'])} "
               f"at f/{st['max_at_f_number']:g}")
    elif name == "senses_tip_tilt_focus":
        num = f"all three modes at {', '.join(st['wavelengths_sensing_all_three_nm']) or 'no'} nm"
    elif name == "mode_count":
        counts = list(st["guided_modes_by_wavelength_nm"].values())
        num = f"{min(counts)}-{max(counts)} guided modes for {st['ports']} ports"
    else:
        num = (f"V {_fmt(max(st['V']))}-{_fmt(min(st['V']))} against 2.405 over the band, single-mode above "
               f"{st['single_mode_above_nm']:.0f} nm")
    return f"{STATEMENT_TEXT[name]} {'yes' if st['satisfied'] else 'NO'} ({num})"


def _headline_row(doc: dict[str, Any], cmd: str) -> Row:
    """Which of the paper's lantern statements each preset satisfies, and why the headline rows use theirs."""
    statements = {p: info["paper_statements"] for p, info in doc["presets"].items() if "paper_statements" in info}
    head = statements.get(PL_PRESET, {})
    per_preset = "; ".join(f"{p}: " + ", ".join(_statement_text(k, v) for k, v in st.items())
                           for p, st in statements.items())
    others_blind = [p for p, st in statements.items()
                    if p != PL_PRESET and not st["senses_tip_tilt_focus"]["satisfied"]]
    why = (f"the headline rows use {PL_PRESET}: the paper's table read literally"
           + (f", and {', '.join(others_blind)} does not sense all three modes at the paper's achromatic 545 nm"
              if others_blind else ""))
    missed = [STATEMENT_TEXT[k] for k, v in head.items() if not v["satisfied"]]
    return Row("pl-headline-lantern", "the paper's statements about its lantern, satisfied by each preset",
               "4 single-mode ports, f/5.656 maximises the throughput, tip/tilt/focus without crosstalk",
               ("all" if not missed else "not: " + "; ".join(missed)) + f" ({PL_PRESET})", "",
               f"{per_preset}. {why}", cmd, agrees=bool(head) and not missed,
               details={"statements": statements})


def _convergence_text(check: dict[str, Any], method: str, level: str = "default") -> str:
    """``converged`` or ``unconverged`` / ``ill-conditioned`` (by the condition number) with both figures."""
    from wavedriver_wfs.studies.trade_pl import conditioning

    head = "converged" if check.get("converged") else conditioning(check.get("condition_number"))
    return (f"{head}: {_fmt(check.get('default_pm'))} pm with the {level} {method} numerics, "
            f"{_fmt(check.get('fine_pm'))} pm with finer ones, condition number {_fmt(check.get('condition_number'))}")


def _band_text(comp: dict[str, Any]) -> str:
    """The broadband PL's mV 9 figure, or which modes it does not sense."""
    per_mode = comp.get("pl-broadband_per_mode_mv9_pm") or []
    sensed = comp.get("pl-broadband_modes_sensed")
    if sensed is None:
        return "not run"
    if sensed < len(per_mode):
        return (f"{len(per_mode) - sensed} of {len(per_mode)} modes below the SVD cutoff (the wavelengths' "
                f"responses cancel), per mode {_fmts(per_mode)} pm (an unsensed mode shows no noise)")
    return f"{_fmt(comp.get('pl-broadband_sigma_n_mv9_pm'))} pm"


def _fmts(values: Any) -> str:
    return "n/a" if not values else "/".join(_fmt(v) for v in values)


def _fmt(value: Any) -> str:
    x = number(value)
    return "n/a" if x is None else f"{x:.3g}"


def studies() -> list[Study]:
    """The studies of this package, for ``wavedriver reproduce``."""
    return [
        Study("trade-lgs-wfs", ("lgs-wfs-ranking", "lgs-wfs-sigma10-mv", "eac1-vs-eac3", "lowres-zwfs-15z"),
              _lgs_commands, _lgs_rows, quick_note="1,000 frames per series and 5 chop seeds (full: 6,000 and 30)",
              weight=5.0, section=20),
        Study("trade-pl", ("pl-dispersed-sigma10-mv", "zwfs-3px-sigma10-mv", "pl-zwfs-mv3", "pl-achromatic-mv9",
                           "pl-loop-rate-limits", "pl-headline-lantern", "pl-nonlinearity"),
              _pl_commands, _pl_rows, quick_note="1,000 frames per series and the coarse lantern numerics",
              weight=4.0, section=30),
    ]
