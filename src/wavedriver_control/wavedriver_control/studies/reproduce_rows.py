"""This package's rows of ``wavedriver reproduce``: the 1D budget, the requirement limits, the controllers, the FPGA,
and the node graph's loops against the 1D model.

Declared under the entry-point group ``wavedriver.reproduce``; see :mod:`wavedriver_sim.batch.reproduce`.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from wavedriver_control.model.budget import BudgetParams, discrete_stability, optimize
from wavedriver_sim.batch.reproduce import Row, Study, StudyRun, number, relative
from wavedriver_sim.physics.conventions import SIGMA_10_PM

PAPER_DEFAULT_WFE_PM = 64.0      # GUI snapshot at the defaults, Ts = 0.1 s (paper appendix figure)
PAPER_MIN_RATE_HZ = 137.0        # same figure: the slowest loop reaching sigma_10
PAPER_F0_1HZ_TS_MS = 20.0        # "sigma_10 ... for Ts <~ 20 ms" at f0 = 1 Hz
PAPER_TS_0P1_F0_HZ = 0.25        # "f0 < 0.25 Hz" reaches sigma_10 with Ts = 0.1 s
CONTROLLER_SPREAD_MAX = 1.2      # "perform the same": worst / best residual at most this
GRAPH_QUICK_DURATION_S = 120.0
HBDM_RATE_HZ = 100.0             # the default scenario's HBDM rate, where the 1D reference is computed
F0_GRID = ("--f0-min", "0.01", "--f0-max", "10", "--n-f0", "31")  # 10 per decade: f0 = 1 Hz is a grid point


def _budget_commands(out: Path, quick: bool) -> list[list[str]]:
    return [["budget", "--json", "--plot", str(out / "budget.png")],
            ["budget", "--json", "--optimizer", "refine"]]


def _budget_rows(run: StudyRun) -> list[Row]:
    grid, refine = run.stdout_json(0), run.stdout_json(1)
    return [Row(
        "budget-defaults", "1D budget output WFE at the paper's defaults (Ts 0.1 s, tau 1.5 ms, f0 2 Hz, mV -3)",
        PAPER_DEFAULT_WFE_PM, number(grid["output_wfe_pm"]), "pm",
        f"the hwo1dGUI model and its gain x leak grid rule; with exact discrete-time stability the optimum is "
        f"{refine['output_wfe_pm']:.1f} pm (gain {refine['gain']:.2f}, leak {refine['leak']:.2f})",
        run.command_text(0), tolerance=relative(0.05),
        details={"gain": grid["gain"], "leak": grid["leak"], "refine_output_wfe_pm": refine["output_wfe_pm"],
                 "open_loop_wfe_pm": grid["open_loop_wfe_pm"]})]


def _requirements_commands(out: Path, quick: bool) -> list[list[str]]:
    return [["requirements", "--json", *F0_GRID, "--plot", str(out / "requirements.png")]]


def _point_at(points: list[dict], f0: float) -> dict | None:
    return next((p for p in points if math.isclose(p["f0_hz"], f0, rel_tol=1e-6)), None)


def largest_f0_for_ts(points: list[dict], ts_s: float) -> float | None:
    """f0 (Hz) where the slowest frame period reaching the target falls through ``ts_s`` (log-log interpolation)."""
    pts = [(p["f0_hz"], p["ts_limit_s"]) for p in points if p["ts_limit_s"] is not None]
    for (f_a, t_a), (f_b, t_b) in zip(pts, pts[1:]):
        if t_a >= ts_s > t_b:
            w = (math.log(ts_s) - math.log(t_a)) / (math.log(t_b) - math.log(t_a))
            return float(np.exp(math.log(f_a) + w * (math.log(f_b) - math.log(f_a))))
    return None


def _requirements_rows(run: StudyRun) -> list[Row]:
    doc = run.stdout_json()
    at2, at1 = _point_at(doc["points"], 2.0), _point_at(doc["points"], 1.0)
    cmd = run.command_text()
    where = (f"WFE_in {doc['wfe_in_pm']:g} pm, alpha {doc['alpha']:g}, mV {doc['mv']:g}, "
             f"tau {doc['tau_search_s'] * 1e3:g} ms")
    rate = None if at2 is None or not at2["ts_limit_s"] else 1.0 / at2["ts_limit_s"]
    ts1 = None if at1 is None or at1["ts_limit_s"] is None else at1["ts_limit_s"] * 1e3
    f0_lim = largest_f0_for_ts(doc["points"], 0.1)
    return [
        Row("budget-min-rate", f"slowest loop rate reaching sigma_10 at f0 = 2 Hz ({where})", PAPER_MIN_RATE_HZ,
            number(rate), "Hz", "the hwo1dGUI model with the grid's stability rule, bright star", cmd,
            tolerance=relative(0.1)),
        Row("budget-f0-1hz-ts", f"slowest frame period reaching sigma_10 at f0 = 1 Hz ({where})",
            PAPER_F0_1HZ_TS_MS, number(ts1), "ms", "same model; the paper states an upper bound", cmd,
            paper_text="<~ 20 ms", tolerance=relative(0.15)),
        Row("budget-ts-0.1-f0", f"largest f0 reaching sigma_10 with Ts = 0.1 s ({where})", PAPER_TS_0P1_F0_HZ,
            number(f0_lim), "Hz", "same model; interpolated between the f0 grid's points (10 per decade)", cmd,
            paper_text="< 0.25 Hz", tolerance=relative(0.15)),
    ]


def _controllers_commands(out: Path, quick: bool) -> list[list[str]]:
    args = ["controllers", "--out", str(out), "--json"]
    return [args + (["--frames", "6000"] if quick else ["--nn-training", "both"])]


def _controllers_rows(run: StudyRun) -> list[Row]:
    doc = run.file_json("controllers.json")
    cmd = run.command_text()
    residuals = {name: c["residual_pm"] for name, c in doc["controllers"].items()
                 if not name.startswith("perfect") and not c.get("diverged")}
    best, worst = min(residuals.values()), max(residuals.values())
    none_reach = all(r > SIGMA_10_PM for r in residuals.values())
    listing = ", ".join(f"{name} {value:.1f}" for name, value in residuals.items())
    floor = next((c["residual_pm"] for name, c in doc["controllers"].items() if name.startswith("perfect")), None)
    rows = [Row(
        "controllers-m1", "10 Hz M1 loop, mV -3: does any controller reach sigma_10; do they perform alike",
        "none reaches sigma_10; NN ~ integrator ~ LQG",
        f"{'none reaches' if none_reach else 'some reach'} sigma_10; worst / best = {worst / best:.2f} ({listing} pm)",
        "", f"agrees when every controller is above sigma_10 and worst / best <= {CONTROLLER_SPREAD_MAX:g}; "
        + (f"a perfect predictor held one frame gives {floor:.1f} pm: bandwidth error, not the controller"
           if floor is not None else ""),
        cmd, agrees=none_reach and worst / best <= CONTROLLER_SPREAD_MAX, details={"residual_pm": residuals})]
    fp = doc["fpga"]
    ours = fp["ours_111_node_parallel"]
    stream = fp["ours_111_node_stream"]
    # At reuse factor 1 the design does not fit (our model: one DSP per 16-bit product), so it has no
    # latency; ours is the latency at the smallest reuse factor that fits.
    fits = ours.get("fits", True)
    cycles = ours["latency_cycles"] if fits else ours.get("fit_latency_cycles")
    fit_text = ("fits the XCU200" if fits else
                f"needs {ours['dsps']} DSPs ({100 * ours['dsp_fraction']:.0f} % of the XCU200): it does not fit and "
                f"has no latency; ours is the smallest reuse factor that fits, {ours.get('fit_reuse_factor')} "
                f"({ours.get('fit_dsps')} DSPs)")
    stream_cycles = stream["latency_cycles"] if stream.get("fits", True) else stream.get("fit_latency_cycles")
    rows.append(_fpga_row(fp, cycles, stream_cycles, fit_text, ours, fits, cmd))
    return rows


def _fmt(value: Any) -> str:
    x = number(value)
    return "n/a" if x is None else f"{x:.4g}"


def _fpga_row(fp: dict, analytic_cycles, stream_cycles, fit_text: str, ours: dict, fits: bool, cmd: str) -> Row:
    """The paper's FPGA latency against rule4ml's own prediction (the paper's tool) where the extra is installed,
    else against our analytic model."""
    paper_cycles = fp["paper_111_node"]["latency_cycles"]
    analytic = (f"our analytic model: at reuse factor 1 the design {fit_text}: {_fmt(analytic_cycles)} cycles "
                f"(streaming {_fmt(stream_cycles)})")
    details: dict[str, Any] = {"analytic_cycles": analytic_cycles, "stream_cycles": stream_cycles,
                               "dsps": ours["dsps"], "fits": fits, "fit_reuse_factor": ours.get("fit_reuse_factor"),
                               "fit_dsps": ours.get("fit_dsps")}
    r4 = fp.get("rule4ml") or {}
    title = "latency of the 111-node network at ap_fixed<16,6>, reuse factor 1 (XCU200)"
    if not r4.get("available"):
        return Row("fpga-cycles", title, paper_cycles, number(analytic_cycles), "cycles",
                   f"{analytic}; rule4ml, the paper's estimator, is not installed here "
                   f"({r4.get('reason', 'optional extra fpga')}); the paper's figure is a rule4ml estimate, not a "
                   "synthesis", cmd, tolerance=relative(0.25), details=details)
    v1 = {reading: next(r for r in r4[reading] if r["family"] == "v1-mlp")
          for reading in ("node_counts", "keras_layers")}
    nodes, keras = v1["node_counts"], v1["keras_layers"]
    others = ", ".join(f"{r['family']} {_fmt(r['cycles'])}" for r in r4["node_counts"] if r["family"] != "v1-mlp")
    details |= {"rule4ml": r4}
    return Row("fpga-cycles", title, paper_cycles, number(nodes["cycles"]), "cycles",
               f"rule4ml 0.2.0's v1 MLP (rule4ml 0.1.x's predictor), alveo-u200, Latency strategy, ReLU: "
               f"111-111-111-1 read as node counts gives {_fmt(nodes['cycles'])} cycles, DSP "
               f"{_fmt(nodes['dsp_pct'])} %, LUT {_fmt(nodes['lut_pct'])} % (paper 3.39 / 46.46 %); four dense layers "
               f"of 111 give {_fmt(keras['cycles'])} cycles, DSP {_fmt(keras['dsp_pct'])} %, LUT "
               f"{_fmt(keras['lut_pct'])} %, BRAM {_fmt(keras['bram_pct'])} % (paper 2.01 %); the v2 families: "
               f"{others}; {analytic}",
               cmd, tolerance=relative(0.25), ours_paper_convention=number(keras["cycles"]),
               convention="four dense layers of 111 nodes (a Dense(111) input layer, two hidden, Dense(1)): the "
                          "reading under which rule4ml gives the paper's cycles, DSP and LUT",
               details=details)


def _m1_commands(out: Path, quick: bool) -> list[list[str]]:
    """The M1 loop alone with its node default, then with the paper's grid-rule pair at the budget's defaults."""
    gain, leak = _paper_m1_pair()
    duration = ["--duration", f"{GRAPH_QUICK_DURATION_S:g}"] if quick else []
    paper_pair = ["--set", f"m1_metrology_loop.gain={gain:.4f}", "--set", f"m1_metrology_loop.leak={leak:.4f}"]
    return [["launch", "m1_only", "--composed", "--bag", str(out / "bag"), *duration],
            ["analyze", str(out / "bag"), "--json", "--report", "--out", str(out / "analysis")],
            ["launch", "m1_only", "--composed", "--bag", str(out / "bag_paper_pair"), *duration, *paper_pair],
            ["analyze", str(out / "bag_paper_pair"), "--json", "--no-plots", "--report", "--out",
             str(out / "analysis_paper_pair")]]


def _paper_m1_pair() -> tuple[float, float]:
    """(gain, leak) of the paper's GUI at its defaults (the budget's grid rule, Ts = 0.1 s)."""
    grid = optimize(BudgetParams(), "grid")
    if grid.gain is None or grid.leak is None:
        raise RuntimeError(f"the 1D budget finds no stable pair at its defaults: {grid.message}")
    return float(grid.gain), float(grid.leak)


def _m1_rows(run: StudyRun) -> list[Row]:
    ours, paper_pair = (_segment(run.stdout_json(i), "m1_metrology") for i in (1, 3))
    gain, leak = _paper_m1_pair()
    margin = discrete_stability(BudgetParams().ts, BudgetParams().tau, gain, leak).gain_margin
    return [Row(
        "graph-m1-only", "M1 laser-metrology loop alone at 10 Hz in the node graph: segment-mode residual",
        PAPER_DEFAULT_WFE_PM, number(ours["closed_loop_wfe_pm"]), "pm",
        f"the node's default gain/leak is the 1D optimum exact on the loop's frames with the budget's stability "
        f"margins; the paper's grid-rule pair (gain {gain:.3f}, leak {leak:.3f}) has an exact gain margin of "
        f"{margin:.2f}; open loop "
        f"{ours['open_loop_wfe_pm']:.1f} pm",
        run.command_text(None), paper_text="64 pm (1D model)", tolerance=relative(0.1),
        ours_paper_convention=number(paper_pair["closed_loop_wfe_pm"]),
        convention="the graph with the paper's grid-rule gain and leak",
        details={"open_loop_wfe_pm": ours["open_loop_wfe_pm"]})]


def _hbdm_commands(out: Path, quick: bool) -> list[list[str]]:
    """The default scenario (the two-stage pair) and the same run with M1 off (the HBDM alone), same seed; the
    1D model at the HBDM's rate."""
    duration = ["--duration", f"{GRAPH_QUICK_DURATION_S:g}"] if quick else []
    return [["launch", "default", "--composed", "--bag", str(out / "bag"), *duration],
            ["analyze", str(out / "bag"), "--json", "--report", "--out", str(out / "analysis")],
            ["launch", "default", "--composed", "--bag", str(out / "bag_m1_off"), *duration,
             "--set", "m1_metrology_loop.mode=off"],
            ["analyze", str(out / "bag_m1_off"), "--json", "--no-plots", "--report", "--out",
             str(out / "analysis_m1_off")],
            ["budget", "--json", "--ts", f"{1.0 / HBDM_RATE_HZ:g}", "--mv", "-15", "--optimizer", "refine"]]


def _segment(analysis: dict, loop: str) -> dict:
    return analysis["loops"][loop]["groups"]["segment"]


def _stroke(analysis: dict, mirror: str) -> float | None:
    return number((analysis.get("strokes") or {}).get(mirror, {}).get("rms_pm"))


def _hbdm_rows(run: StudyRun) -> list[Row]:
    from wavedriver_control.model.loop_defaults import DESIGN_INPUTS, NODE_DEFAULTS, sampled_loop_wfe_pm
    from wavedriver_control.model.two_stage import TUNED, TwoStageDesign, evaluate

    pair_doc, alone_doc, budget = run.stdout_json(1), run.stdout_json(3), run.stdout_json(4)
    rate = pair_doc["scenario"]["hbdm_rate_hz"]
    if rate != HBDM_RATE_HZ:
        raise RuntimeError(f"the default scenario's HBDM runs at {rate:g} Hz, the 1D reference at {HBDM_RATE_HZ:g} Hz")
    pair, alone = _segment(pair_doc, "hbdm"), _segment(alone_doc, "hbdm")
    pair_pm, alone_pm = number(pair["closed_loop_wfe_pm"]), number(alone["closed_loop_wfe_pm"])
    sampled_pm, _ = sampled_loop_wfe_pm(DESIGN_INPUTS["hbdm_segments"], *NODE_DEFAULTS["hbdm_segments"])
    model = evaluate(TwoStageDesign(), TUNED["offload+split"], "offload+split")
    model_alone = evaluate(TwoStageDesign(), TUNED["offload+split"], "off")
    verdict = "misses" if alone_pm is not None and alone_pm > SIGMA_10_PM else "meets"
    stroke_pair, stroke_alone = _stroke(pair_doc, "hbdm"), _stroke(alone_doc, "hbdm")
    cmd = run.command_text(None)
    return [
        Row("graph-hbdm", f"HBDM alone (M1 off) at {rate:g} Hz in the node graph: segment-mode residual without the "
            "global piston", float(budget["output_wfe_pm"]), alone_pm, "pm",
            f"the same loop modelled on its own frames (frame averaging and aliasing, the node's gain and leak) gives "
            f"{sampled_pm:.2f} pm, the 1D continuous model {budget['output_wfe_pm']:.2f} pm; the graph {verdict} "
            f"sigma_10 at {rate:g} Hz (the paper needs {PAPER_MIN_RATE_HZ:g} Hz); with the global piston "
            f"{alone['closed_loop_wfe_with_global_piston_pm']:.1f} pm", cmd,
            paper_text=f"{budget['output_wfe_pm']:.1f} pm (1D model at {rate:g} Hz)", tolerance=relative(0.15),
            details={"sampled_model_pm": sampled_pm, "open_loop_wfe_pm": alone["open_loop_wfe_pm"],
                     "hbdm_stroke_rms_pm": stroke_alone, "duration_s": alone_doc["scenario"]["duration_s"]}),
        Row("graph-two-stage", "WaveDriver graph (the default scenario): the M1 loop offloading the HBDM, against "
            "the HBDM alone on the same seed: segment-mode residual", "n/a" if alone_pm is None else alone_pm, pair_pm,
            "pm",
            f"the pair designed as one (woofer-tweeter offload, split compensation, gains from the joint tuning): its "
            f"two-rate model gives {model.residual_pm:.2f} pm against {model_alone.residual_pm:.2f} pm alone; the "
            f"M1 loop buys HBDM stroke, not residual: HBDM stroke rms {_fmt(stroke_pair)} pm against "
            f"{_fmt(stroke_alone)} pm alone (model {model.hbdm_stroke_pm:.1f} / {model_alone.hbdm_stroke_pm:.1f} pm); "
            f"M1 in series on its own metrology and 1D optimum was worse than the HBDM alone (docs/two_stage.md)",
            cmd, paper_text="a two-stage system designed as one is never worse than its second stage alone "
                            f"(HBDM alone {_fmt(alone_pm)} pm)", tolerance=relative(0.02),
            details={"model_pair_pm": model.residual_pm, "model_alone_pm": model_alone.residual_pm,
                     "hbdm_stroke_rms_pm": stroke_pair, "hbdm_stroke_rms_alone_pm": stroke_alone,
                     "m1_stroke_rms_pm": _stroke(pair_doc, "m1"),
                     "with_global_piston_pm": pair["closed_loop_wfe_with_global_piston_pm"]}),
    ]


def studies() -> list[Study]:
    """The studies of this package, for ``wavedriver reproduce``."""
    return [
        Study("budget", ("budget-defaults",), _budget_commands, _budget_rows, weight=0.1, section=10),
        Study("requirements", ("budget-min-rate", "budget-f0-1hz-ts", "budget-ts-0.1-f0"),
              _requirements_commands, _requirements_rows, weight=0.3, section=11),
        Study("controllers", ("controllers-m1", "fpga-cycles"), _controllers_commands, _controllers_rows,
              quick_note="6,000 frames (full: 12,000) and the supervised NN only (full: supervised and DDPG)",
              weight=2.0, section=40),
        Study("graph-m1-only", ("graph-m1-only",), _m1_commands, _m1_rows, weight=1.0, section=50,
              quick_note=f"{GRAPH_QUICK_DURATION_S:g} s simulated per run (full: the scenario's 600 s)"),
        Study("graph-hbdm", ("graph-hbdm", "graph-two-stage"), _hbdm_commands, _hbdm_rows, weight=6.0, section=51,
              quick_note=f"{GRAPH_QUICK_DURATION_S:g} s simulated per run (full: the scenario's 600 s)"),
    ]
