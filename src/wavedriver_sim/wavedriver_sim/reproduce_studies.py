"""This package's rows of ``wavedriver reproduce``: the node graph against the paper's 1D model.

Each study launches the graph (``--composed``, its own ROS domain from the launcher), analyses the
bag and runs the 1D budget at the same loop rate, all as ``wavedriver`` commands.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from wavedriver_sim.reproduce import Row, Study, StudyRun, number, relative

PAPER_M1_ONLY_PM = 64.0     # the 1D model at 10 Hz (paper appendix figure)
PAPER_MIN_RATE_HZ = 137.0   # the slowest loop reaching sigma_10 in the same figure
QUICK_DURATION_S = 120.0
HBDM_RATE_HZ = 100.0        # the default scenario's HBDM rate, where the 1D reference is computed


def _graph_commands(scenario: str, rate_hz: float) -> Any:
    def commands(out: Path, quick: bool) -> list[list[str]]:
        launch = ["launch", scenario, "--composed", "--bag", str(out / "bag")]
        if quick:
            launch += ["--duration", f"{QUICK_DURATION_S:g}"]
        return [launch, ["analyze", str(out / "bag"), "--json", "--out", str(out / "analysis")],
                ["budget", "--json", "--ts", f"{1.0 / rate_hz:g}", "--mv", "-15", "--optimizer", "refine"]]
    return commands


def _segment(loop: dict) -> dict:
    return loop["groups"]["segment"]


def _m1_rows(run: StudyRun) -> list[Row]:
    doc, budget = run.stdout_json(1), run.stdout_json(2)
    seg = _segment(doc["loops"]["m1_metrology"])
    return [Row(
        "graph-m1-only", "M1 laser-metrology loop alone at 10 Hz in the node graph: segment-mode residual",
        PAPER_M1_ONLY_PM, number(seg["closed_loop_wfe_pm"]), "pm",
        f"the graph's sampled loop against the paper's 1D model (64 pm); our exact discrete 1D optimum at "
        f"10 Hz with a bright star is {budget['output_wfe_pm']:.1f} pm; open loop {seg['open_loop_wfe_pm']:.1f} pm",
        run.command_text(None), paper_text="64 pm (1D model)", tolerance=relative(0.1),
        details={"open_loop_wfe_pm": seg["open_loop_wfe_pm"], "budget_refine_pm": budget["output_wfe_pm"],
                 "duration_s": doc["scenario"]["duration_s"]})]


def _hbdm_rows(run: StudyRun) -> list[Row]:
    doc, budget = run.stdout_json(1), run.stdout_json(2)
    loop = doc["loops"]["science"]
    seg = _segment(loop)
    ours = number(seg["closed_loop_wfe_pm"])
    rate = doc["scenario"]["hbdm_rate_hz"]
    if rate != HBDM_RATE_HZ:
        raise RuntimeError(f"the default scenario's HBDM runs at {rate:g} Hz, the 1D reference at {HBDM_RATE_HZ:g} Hz")
    verdict = "misses" if ours is not None and ours > 10.0 else "meets"
    return [Row(
        "graph-hbdm", f"WaveDriver graph, HBDM at {rate:g} Hz after the 10 Hz M1 loop: segment-mode residual",
        number(budget["output_wfe_pm"]), ours, "pm",
        f"the paper's 1D model at {rate:g} Hz (exact discrete optimum, bright LGS) is the reference; the graph "
        f"{verdict} sigma_10 at {rate:g} Hz, where the paper needs {PAPER_MIN_RATE_HZ:g} Hz; the graph adds the M1 "
        f"loop in series and the LGS WFS noise",
        run.command_text(None), paper_text=f"{budget['output_wfe_pm']:.1f} pm (1D model at {rate:g} Hz)",
        tolerance=relative(0.15),
        details={"open_loop_wfe_pm": seg["open_loop_wfe_pm"], "duration_s": doc["scenario"]["duration_s"],
                 "budget_gain": budget["gain"], "budget_leak": budget["leak"]})]


def studies() -> list[Study]:
    """The studies of this package, for ``wavedriver reproduce``."""
    note = f"{QUICK_DURATION_S:g} s simulated (full: the scenario's 600 s)"
    return [
        Study("graph-m1-only", ("graph-m1-only",), _graph_commands("m1_only", 10.0), _m1_rows,
              quick_note=note, weight=1.0, section=50),
        Study("graph-hbdm", ("graph-hbdm",), _graph_commands("default", HBDM_RATE_HZ), _hbdm_rows,
              quick_note=note, weight=3.0, section=51),
    ]
