"""This package's rows of ``wavedriver reproduce``: the LGS WFS trade and the photonic lantern vs the ZWFS.

Declared under the entry-point group ``wavedriver.reproduce``; see :mod:`wavedriver_sim.reproduce`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from wavedriver_sim.reproduce import Row, Study, StudyRun, absolute, number, relative

PAPER_LGS_SIGMA10_MV = -3.0   # "a LGS (mV <~ -3) is needed to reach sigma_10" (trade figure caption)
PAPER_LOW_ORDER_PM = 25.0     # low-order ZWFS, 15 Zernikes, mV 3
LGS_QUICK = ["--frames", "1000", "--seeds", "5"]
PL_QUICK = ["--frames", "1000", "--coarse"]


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
    eac3_mv = _crossing(sweep["zwfs/eac3"])
    low = doc["low_order_check"]["by_photometry"]["first-principles"]
    return [
        Row("lgs-wfs-ranking", "most sensitive LGS WFS on the 111 EAC1 segment modes (mV reaching sigma_10)",
            "ZWFS most sensitive", f"{ranking}", "",
            "ranked by the magnitude where each sensor's sigma_n per mode reaches sigma_10", cmd,
            agrees=bool(ranked) and ranked[0] == "zwfs", details={"mv_at_sigma10": eac1}),
        Row("lgs-wfs-sigma10-mv", "mV where the ZWFS reaches sigma_10 per segment mode (EAC1)",
            PAPER_LGS_SIGMA10_MV, zwfs_mv, "mag",
            "first-principles photon count and full-pupil-normalised modes; the ideal sensor's Cramer-Rao floor "
            f"already reaches sigma_10 at mV {_ideal_crossing(zwfs):+.1f}" if _ideal_crossing(zwfs) is not None
            else "first-principles photon count and full-pupil-normalised modes",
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
    return [["trade", "pl", "--out", str(out), "--serial", *(PL_QUICK if quick else [])]]


def _pl_rows(run: StudyRun) -> list[Row]:
    from wavedriver_wfs.trade_pl import PAPER as PAPER_PL  # hcipy and the lantern: only where the rows are made

    doc = run.file_json("trade_pl.json")
    cmd = run.command_text()
    comp = doc["comparison"]
    loop = doc["loop_rate"]
    f = doc["f_number"]
    return [
        Row("pl-dispersed-sigma10-mv", f"mV where the dispersed PL reaches sigma_10 on tip/tilt/focus (f/{f:g})",
            PAPER_PL["dispersed_mv_at_sigma10"], number(comp["pl-dispersed_mv_at_sigma10"]), "mag",
            "literal lantern geometry, port loss kept", cmd, tolerance=absolute(0.5)),
        Row("zwfs-3px-sigma10-mv", "mV where the 3 px achromatic ZWFS reaches sigma_10 on tip/tilt/focus",
            PAPER_PL["zwfs_mv_at_sigma10"], number(comp["zwfs_mv_at_sigma10"]), "mag",
            "3 detector pixels across the pupil, 545 nm", cmd, tolerance=absolute(0.5)),
        Row("pl-zwfs-mv3", "sigma_n at mV 3: dispersed PL (3 px ZWFS in the reason)",
            PAPER_PL["pl_sigma_n_mv3_pm"], number(comp["pl-dispersed_sigma_n_mv3_pm"]), "pm",
            f"ZWFS: ours {comp['zwfs_sigma_n_mv3_pm']:.1f} pm, paper ~{PAPER_PL['zwfs_sigma_n_mv3_pm']:g} pm", cmd,
            paper_text=f"<~ {PAPER_PL['pl_sigma_n_mv3_pm']:g} pm (ZWFS ~{PAPER_PL['zwfs_sigma_n_mv3_pm']:g})",
            tolerance=relative(0.25), details={"zwfs_pm": comp["zwfs_sigma_n_mv3_pm"]}),
        Row("pl-achromatic-mv9", "achromatic PL at mV 9: sigma_n on tip/tilt/focus integrated to 5 Hz",
            PAPER_PL["achromatic_sigma_n_mv9_pm"], number(comp["pl-achromatic_sigma_n_mv9_pm"]), "pm",
            "literal lantern geometry, port loss kept", cmd, tolerance=relative(0.25)),
        Row("pl-loop-rate-limits", "faint-star (mV 9) loop limit: band where noise reaches sigma_10",
            PAPER_PL["loop_f10_hz"], number(loop["f_integrated_noise_reaches_sigma10_hz"]), "Hz",
            f"frame rate {loop['max_frame_rate_hz']:.3g} Hz, 0 dB bandwidth {loop['max_0dB_bandwidth_hz']:.3g} Hz "
            f"(paper {PAPER_PL['loop_frame_rate_hz']:g} / {PAPER_PL['loop_bandwidth_hz']:g} Hz); they follow from "
            f"the mV 9 sigma_n", cmd,
            paper_text=f"{PAPER_PL['loop_f10_hz']:g} / {PAPER_PL['loop_frame_rate_hz']:g} / "
                       f"{PAPER_PL['loop_bandwidth_hz']:g} Hz",
            tolerance=relative(0.25)),
        Row("pl-nonlinearity", "noiseless reconstruction error of the achromatic PL over the open-loop series",
            PAPER_PL["nonlinearity_rmse_pm"], number(comp["nonlinearity_rmse_pm"]["pl-achromatic"]), "pm",
            "set by the simulation's resolution, as the paper says", cmd, tolerance=relative(0.5)),
    ]


def studies() -> list[Study]:
    """The studies of this package, for ``wavedriver reproduce``."""
    return [
        Study("trade-lgs-wfs", ("lgs-wfs-ranking", "lgs-wfs-sigma10-mv", "eac1-vs-eac3", "lowres-zwfs-15z"),
              _lgs_commands, _lgs_rows, quick_note="1,000 frames per series and 5 chop seeds (full: 6,000 and 30)",
              weight=5.0, section=20),
        Study("trade-pl", ("pl-dispersed-sigma10-mv", "zwfs-3px-sigma10-mv", "pl-zwfs-mv3", "pl-achromatic-mv9",
                           "pl-loop-rate-limits", "pl-nonlinearity"),
              _pl_commands, _pl_rows, quick_note="1,000 frames per series and the coarse BPM grid (1 um pixels)",
              weight=4.0, section=30),
    ]
