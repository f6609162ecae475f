"""``wavedriver reproduce``: rows and verdicts, study discovery, failures as rows, the report, real runs."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from wavedriver_control.studies.reproduce_rows import largest_f0_for_ts
from wavedriver_control.studies.reproduce_rows import studies as control_studies
from wavedriver_sim.batch.reproduce import (
    Row,
    Study,
    StudyRun,
    absolute,
    discover,
    execute,
    relative,
    row_from_json,
    run_command,
    select,
)
from wavedriver_sim.cli.reproduce import plot_ratios, report_markdown
from wavedriver_sim.errors import InputError

pytestmark = pytest.mark.graph

# The row ids issue 15 asks for, in its table's order.
ISSUE_ROWS = (
    "budget-defaults", "budget-min-rate", "budget-f0-1hz-ts", "budget-ts-0.1-f0",
    "lgs-wfs-ranking", "lgs-wfs-sigma10-mv", "eac1-vs-eac3", "lowres-zwfs-15z",
    "pl-dispersed-sigma10-mv", "zwfs-3px-sigma10-mv", "pl-zwfs-mv3", "pl-achromatic-mv9", "pl-loop-rate-limits",
    "pl-headline-lantern", "pl-nonlinearity", "controllers-m1", "fpga-cycles", "graph-m1-only", "graph-hbdm",
    "graph-two-stage",
)
JSON_KEYS = {"id", "paper", "ours", "unit", "verdict", "reason", "command"}


def _row(**kw) -> Row:
    base = dict(id="x", quantity="q", paper=10.0, ours=10.5, unit="pm", reason="r", command="c",
                tolerance=relative(0.1))
    return Row(**(base | kw))


def test_verdicts_follow_the_tolerance():
    assert _row(ours=10.9).verdict == "agrees"
    assert _row(ours=11.1).verdict == "differs"
    assert _row(ours=8.9).verdict == "differs"
    mag = _row(paper=-3.0, ours=-2.4, unit="mag", tolerance=absolute(0.5))
    assert mag.verdict == "differs" and mag.ratio is None and mag.difference == pytest.approx(0.6)
    assert _row(paper=-3.0, ours=-2.6, tolerance=absolute(0.5)).verdict == "agrees"
    assert _row(ours=None).verdict == "failed"
    assert _row(error="boom").verdict == "failed"
    text = _row(paper="none reaches", ours="none reaches", tolerance=None, agrees=True)
    assert text.verdict == "agrees" and text.ratio is None
    assert _row(ours=12.0).ratio == pytest.approx(1.2)


def test_paper_convention_has_its_own_verdict():
    row = _row(paper=25.0, ours=6.6, ours_paper_convention=25.8, convention="quadrature")
    assert row.verdict == "differs" and row.verdict_paper_convention == "agrees"
    assert _row().verdict_paper_convention is None


def test_row_json_round_trip():
    row = _row(ours_paper_convention=9.0, details={"a": 1})
    doc = json.loads(json.dumps(row.to_json_dict()))
    assert JSON_KEYS <= set(doc) and doc["verdict"] == "agrees" and doc["ratio"] == pytest.approx(1.05)
    assert row_from_json(doc) == row


def test_every_issue_row_is_declared_once():
    found = [rid for s in discover() for rid in s.row_ids]
    assert sorted(found) == sorted(ISSUE_ROWS)
    assert len(set(s.name for s in discover())) == len(discover())


def test_select_names_unknown_rows():
    studies = discover()
    assert [s.name for s in select(studies, ["graph-hbdm"])] == ["graph-hbdm"]
    assert select(studies, None) == studies
    with pytest.raises(InputError, match="no-such-row"):
        select(studies, ["no-such-row"])


def test_failed_command_becomes_failed_rows_with_the_log(tmp_path):
    study = Study("broken", ("broken-a", "broken-b"), lambda out, quick: [["budget", "--ts", "-1"]],
                  lambda run: [])
    result = execute(study, tmp_path / "broken", quick=True)
    rows = [row_from_json(d) for d in result["rows"]]
    assert [r.id for r in rows] == ["broken-a", "broken-b"]
    assert all(r.verdict == "failed" for r in rows)
    assert "exited with code 2" in rows[0].error and "ts" in rows[0].error.lower()


def test_missing_rows_are_reported(tmp_path):
    study = Study("partial", ("p-a", "p-b"), lambda out, quick: [["budget", "--json"]],
                  lambda run: [_row(id="p-a", ours=run.stdout_json()["output_wfe_pm"], paper=64.0)])
    rows = {d["id"]: d for d in execute(study, tmp_path / "p", quick=True)["rows"]}
    assert rows["p-a"]["verdict"] == "agrees", rows["p-a"]["error"]
    assert rows["p-b"]["verdict"] == "failed"
    assert "p-b" in rows["p-b"]["error"]


def test_largest_f0_interpolates_log_log():
    points = [{"f0_hz": f, "ts_limit_s": 0.02 / f} for f in (0.01, 0.1, 1.0)]  # Ts limit ~ 1/f0
    assert largest_f0_for_ts(points, 0.1) == pytest.approx(0.2)
    assert largest_f0_for_ts(points, 10.0) is None


def test_report_and_figure(tmp_path):
    rows = [_row(id="a"), _row(id="b", ours=20.0), _row(id="c", paper=-3.0, ours=4.9, unit="mag",
                                                       tolerance=absolute(1.0), ours_paper_convention=-2.5),
            _row(id="d", error="it broke\nsecond line")]
    meta = {"mode": "quick", "engine": {"scheduler": "in-process", "workers": 1}, "wall_time_s": 1.0,
            "code_version": "abc", "date": "today", "figures": {}, "reports": {"s": ["s/analysis/report.html"]}}
    text = report_markdown(rows, [Study("s", ("a",), lambda o, q: [], lambda r: [], quick_note="fewer")], meta)
    assert "1 rows agree" in text and "2 differ" in text and "1 failed" in text
    row_a = next(line for line in text.splitlines() if line.startswith("| `a` |"))
    assert row_a.endswith("| [analysis](s/analysis/report.html) |")  # the row links its study's run report
    assert "## Run reports" in text and "- s: [s/analysis/report.html](s/analysis/report.html)" in text
    for rid in "abcd":
        assert f"`{rid}`" in text
    assert "failed: it broke" in text and "fewer" in text
    plot_ratios(rows, tmp_path / "ratios.png")
    assert (tmp_path / "ratios.png").stat().st_size > 1000


def test_report_has_the_convergence_table_of_a_row():
    table = [{"preset": "p", "figure": "achromatic", "default_pm": 1282.7, "refined_pm": 1319.2, "rel_change": 0.0277,
              "condition_number": 20.9, "verdict": "converged"},
             {"preset": "p", "figure": "broadband", "default_pm": None, "refined_pm": None, "rel_change": None,
              "condition_number": None, "verdict": "not sensed"}]
    meta = {"mode": "full", "engine": {"scheduler": "in-process", "workers": 1}, "wall_time_s": 1.0,
            "code_version": "abc", "date": "today", "figures": {}}
    text = report_markdown([_row(id="a", details={"convergence_table": table})], [], meta)
    lines = text.splitlines()
    start = lines.index("## Numerical convergence (`a`)")
    assert "| preset | figure | default (pm) | refined (pm) | rel change | condition number | verdict |" in lines
    body = [line for line in lines[start:] if line.startswith("| p |")]
    assert body == ["| p | achromatic | 1283 | 1319 | 0.0277 | 20.9 | converged |",
                    "| p | broadband | – | – | – | – | not sensed |"]


def test_cli_budget_rows_serial(tmp_path):
    """The real commands of the two 1D-model studies, through the CLI, JSON and report."""
    out = tmp_path / "rep"
    proc = subprocess.run([sys.executable, "-m", "wavedriver_sim.cli", "reproduce", "--out", str(out), "--quick",
                           "--only", "budget-defaults,budget-min-rate", "--serial", "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["mode"] == "quick"
    ids = [r["id"] for r in doc["rows"]]
    assert ids == ["budget-defaults", "budget-min-rate", "budget-f0-1hz-ts", "budget-ts-0.1-f0"]
    for r in doc["rows"]:
        assert JSON_KEYS <= set(r) and isinstance(r["ours"], float) and r["command"].startswith("./wavedriver ")
    report = (out / "REPORT.md").read_text()
    assert all(f"`{i}`" in report for i in ids) and (out / "ratios.png").exists()
    assert (out / "budget" / "budget.png").exists()


def test_cli_bad_input(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "wavedriver_sim.cli", "reproduce", "--out", str(tmp_path),
                           "--only", "nope", "--serial"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "nope" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "wavedriver_sim.cli", "reproduce", "--serial"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--out" in proc.stderr


def _graph_study_rows(name: str, tmp_path, ros_env, monkeypatch) -> list:
    """A graph study's quick commands with both launches shortened to 20 s, run as reproduce runs them: its rows."""
    study = next(s for s in control_studies() if s.name == name)
    commands = study.commands(tmp_path, True)
    for launch in (commands[0], commands[2]):
        launch[launch.index("--duration") + 1] = "20"
    for key, value in ros_env.items():
        monkeypatch.setenv(key, value)
    stdouts = tuple(run_command(c, tmp_path / "log.txt") for c in commands)
    return study.rows(StudyRun(tmp_path, True, tuple(tuple(c) for c in commands), stdouts))


def test_graph_m1_only_row_from_a_real_run(tmp_path, ros_env, monkeypatch):
    """The graph study's commands (shortened to 20 s) against the rows code: the analysis JSON contract."""
    (row,) = _graph_study_rows("graph-m1-only", tmp_path, ros_env, monkeypatch)
    assert row.id == "graph-m1-only" and row.verdict in ("agrees", "differs")
    assert 20.0 < row.ours < row.details["open_loop_wfe_pm"]  # the loop corrects, bandwidth error remains
    assert row.ours_paper_convention is not None and row.ours_paper_convention != row.ours  # another gain pair
    assert "m1_metrology_loop.gain=" in row.command and Path(tmp_path / "bag" / "metadata.yaml").exists()
    for analysis in ("analysis", "analysis_paper_pair"):  # each run's report, for REPORT.md to link
        assert "M1 loop" in (tmp_path / analysis / "report.html").read_text()


def test_graph_hbdm_rows_from_a_real_run(tmp_path, ros_env, monkeypatch):
    """The default scenario and its M1-off twin (20 s, the same seed) against the rows code: the pair designed
    as one gives the HBDM-alone residual within 2 % (the split makes them equal), and the HBDM alone follows its
    model on the loop's own frames within 5 %."""
    alone, pair = _graph_study_rows("graph-hbdm", tmp_path, ros_env, monkeypatch)
    assert (alone.id, pair.id) == ("graph-hbdm", "graph-two-stage")
    assert pair.ours == pytest.approx(pair.paper, rel=0.02) and pair.verdict == "agrees"
    assert alone.ours == pytest.approx(alone.details["sampled_model_pm"], rel=0.05)
    assert pair.details["hbdm_stroke_rms_pm"] < pair.details["hbdm_stroke_rms_alone_pm"]  # M1 holds part of it
