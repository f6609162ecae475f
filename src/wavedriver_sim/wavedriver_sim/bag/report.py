"""One page per run: ``report.html``, self-contained (figures embedded as data URIs, no script, no external file).

Made from the analysis summary (:func:`wavedriver_sim.bag.analysis.summary`, the document ``analyze --json``
prints) and the rendered figures (:func:`wavedriver_sim.bag.figures.render_figures`): the run (scenario, seed,
duration, the code version that recorded it and the one that analysed it), the loops' closed/open/sigma_n figures
per mode group against sigma_10 (and over the requirement band), each loop's error transfer function measured
against its model (0 dB bandwidth, peak amplification, the time-domain check), the strokes, the sensors, the
figures, the notes (loops that correct nothing, the global piston convention, the stroke definition, what was
inferred) and every scenario parameter.  Every number shown in a table carries the JSON path it comes from and
its value (``data-key``, ``data-value``), so a reader (or a test) can tie the page to summary.json.
"""
from __future__ import annotations

import base64
import html
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from wavedriver_sim.atomic_file import write_text_atomic

CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1500px; padding: 0 1em; color: #222; }
h1 { font-size: 1.45em; margin-bottom: 0.2em; } h2 { font-size: 1.15em; margin-top: 1.6em;
border-bottom: 1px solid #ccc; } table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.86em; }
th, td { border: 1px solid #d4d4d4; padding: 0.22em 0.5em; text-align: right; vertical-align: top; }
th { background: #f1f1f1; } td.text, th.text { text-align: left; } td.fail { color: #b00020; font-weight: 600; }
td.pass { color: #1b6e20; font-weight: 600; } figure { margin: 1em 0; } figure img { max-width: 100%;
border: 1px solid #ddd; } figcaption { font-size: 0.85em; color: #555; } .meta { color: #444; font-size: 0.92em; }
ul.notes li { margin: 0.15em 0; font-size: 0.9em; } code { font-size: 0.92em; }
"""

DIGITS = 4  # significant digits of the numbers in the tables (their data-value attributes keep the JSON's)


def fmt(value: Any, digits: int = DIGITS) -> str:
    """How the report shows a number: ``digits`` significant digits ('n/a' for None)."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        return f"{value:.{digits}g}"
    return str(value)


def _get(doc: Mapping, key: str) -> Any:
    node: Any = doc
    for part in key.split("|"):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _cell(doc: Mapping, key: str, unit: str = "", digits: int = DIGITS) -> str:
    """A table cell holding the JSON value at ``key`` ('|'-separated path), with data-key and data-value."""
    value = _get(doc, key)
    data = "" if value is None else f' data-value="{html.escape(json.dumps(value))}"'
    text = fmt(value, digits) + (f" {unit}" if unit and value is not None else "")
    return f'<td data-key="{html.escape(key)}"{data}>{html.escape(text)}</td>'


def _text(value: Any, cls: str = "text") -> str:
    return f'<td class="{cls}">{html.escape(fmt(value) if not isinstance(value, str) else value)}</td>'


def _table(head: Iterable[str], rows: Iterable[Iterable[str]], text_columns: int = 1) -> str:
    cells = "".join(f'<th{" class=text" if i < text_columns else ""}>{html.escape(h)}</th>'
                    for i, h in enumerate(head))
    body = "".join(f"<tr>{''.join(r)}</tr>" for r in rows)
    return f"<table><thead><tr>{cells}</tr></thead><tbody>{body}</tbody></table>"


def _notes(items: Iterable[str]) -> str:
    items = [i for i in items if i]
    return "<ul class=notes>" + "".join(f"<li>{html.escape(i)}</li>" for i in items) + "</ul>" if items else ""


def _loops_table(doc: Mapping) -> str:
    sigma10 = doc.get("sigma10_pm")
    rows = []
    for name, lp in doc.get("loops", {}).items():
        own = list(lp.get("groups", {}))
        groups = ([("all", None)] if len(own) != 1 else []) + [(g, g) for g in own]
        for label, g in groups:
            base = f"loops|{name}" if g is None else f"loops|{name}|groups|{g}"
            closed = _get(doc, f"{base}|closed_loop_wfe_pm")
            meets = None if closed is None or sigma10 is None else closed <= sigma10
            req = lp.get("requirement_band", {}).get(g or "all")
            req_cells = ([_cell(doc, f"loops|{name}|requirement_band|{g or 'all'}|closed_loop_wfe_pm"),
                          _cell(doc, f"loops|{name}|requirement_band|{g or 'all'}|open_loop_wfe_pm"),
                          _text(f"{req['f_min_hz']:.3g}-{req['f_max_hz']:.3g} Hz ({req['from']})")]
                         if req else [_text("", "text")] * 3)
            rows.append([_text(name), _text("all modes" if g is None else g),
                         _cell(doc, f"{base}|n_modes") if g is not None else _text(""),
                         _cell(doc, f"loops|{name}|rate_hz", "Hz"),
                         _cell(doc, f"{base}|closed_loop_wfe_pm"), _cell(doc, f"{base}|open_loop_wfe_pm"),
                         _cell(doc, f"{base}|sigma_n_pm"),
                         _text("meets" if meets else "fails" if meets is not None else "n/a",
                               "pass" if meets else "fail" if meets is not None else "text"),
                         _cell(doc, f"{base}|closed_loop_wfe_with_global_piston_pm"), *req_cells])
    head = ["loop", "group", "modes", "rate", "closed [pm]", "open [pm]", "sigma_n [pm]",
            f"vs sigma_10 = {fmt(sigma10)} pm", "closed with global piston [pm]", "closed, requirement band [pm]",
            "open, requirement band [pm]", "requirement band"]
    return _table(head, rows, text_columns=2)


def _etf_table(doc: Mapping) -> str:
    rows = []
    for key, e in doc.get("etf", {}).items():
        k = f"etf|{key}"
        c = e.get("controller") or {}
        model = e.get("modelled") or {}
        td = model.get("time_domain") or {}
        band = e["measured"].get("bandwidth_band_hz") or [None, None]
        rows.append([
            _text(e["loop"]), _text(e["group"]),
            _text(", ".join(x for x in (f"{fmt(c.get('rate_hz'))} Hz" if c else "",
                                        f"tau {fmt(1e3 * c['latency_s'])} ms" if c.get("latency_s") is not None
                                        else "", f"g {fmt(c.get('gain'))}, l {fmt(c.get('leak'))}" if c else "")
                            if x) or "not in the bag"),
            _text(e.get("model_form") or "no model"),
            _cell(doc, f"{k}|measured|bandwidth_hz", "Hz"),
            _text("n/a" if None in band else f"{band[0]:.4g}-{band[1]:.4g} Hz"),
            _cell(doc, f"{k}|modelled|bandwidth_hz", "Hz"),
            _cell(doc, f"{k}|measured|peak|db", "dB"), _cell(doc, f"{k}|measured|peak|f_hz", "Hz"),
            _cell(doc, f"{k}|modelled|peak|db", "dB"), _cell(doc, f"{k}|modelled|peak|f_hz", "Hz"),
            _cell(doc, f"{k}|modelled|fraction_of_bins_within_band"),
            _cell(doc, f"{k}|modelled|time_domain|loop_mismatch", digits=2) if td else _text("n/a", "text"),
            _cell(doc, f"{k}|modelled|time_domain|sensor_error_beyond_noise", digits=2)
            if td.get("sensor_error_beyond_noise") is not None else _text("n/a", "text"),
        ])
    head = ["loop", "group", "controller (from the bag)", "model form", "0 dB bandwidth, measured",
            "its band", "0 dB bandwidth, model", "peak, measured", "at", "peak, model", "at",
            "bins with the model inside the band", "time domain: loop vs model", "sensor error beyond noise"]
    return _table(head, rows, text_columns=4)


def _strokes_table(doc: Mapping) -> str:
    rows = [[_text(name), _text(st["topic"]), _cell(doc, f"strokes|{name}|rms_pm"),
             _cell(doc, f"strokes|{name}|rms_with_global_piston_pm"), _cell(doc, f"strokes|{name}|peak_pm"),
             _cell(doc, f"strokes|{name}|drift_rate_pm_per_s"), _cell(doc, f"strokes|{name}|mean_first_tenth_pm"),
             _cell(doc, f"strokes|{name}|mean_last_tenth_pm"), _cell(doc, f"strokes|{name}|limit_pm"),
             _cell(doc, f"strokes|{name}|fraction_at_limit")]
            for name, st in doc.get("strokes", {}).items()]
    return _table(["mirror", "topic", "rms [pm]", "rms with global piston [pm]", "peak [pm]", "drift [pm/s]",
                   "mean, first tenth [pm]", "mean, last tenth [pm]", "range [pm]", "fraction at the range"],
                  rows, text_columns=2)


def _sensors_table(doc: Mapping) -> str:
    rows = [[_text(name), _text(se["topic"]), _cell(doc, f"sensors|{name}|rate_hz", "Hz"),
             _cell(doc, f"sensors|{name}|n_modes"), _cell(doc, f"sensors|{name}|sigma_n_pm"),
             _cell(doc, f"sensors|{name}|sigma_n_total_pm"),
             _text(", ".join(f"{g} {fmt(v)} pm" for g, v in se.get("groups_sigma_n_pm", {}).items()))]
            for name, se in doc.get("sensors", {}).items()]
    return _table(["sensor", "topic", "rate", "modes", "sigma_n per mode [pm]", "sigma_n, modes in quadrature [pm]",
                   "per group"], rows, text_columns=2)


def _scenario_table(scenario: Mapping | None) -> str:
    if not scenario:
        return "<p>no scenario in the bag</p>"
    rows = []
    for k, v in scenario.items():
        text = ", ".join(map(str, v)) if isinstance(v, list) else json.dumps(v) if isinstance(v, dict) else str(v)
        rows.append([_text(k), f'<td class="text" data-key="scenario|{html.escape(k)}">{html.escape(text)}</td>'])
    return _table(["parameter", "value"], rows, text_columns=2)


FIGURE_CAPTIONS = {
    "etf": "error transfer function of loop {loop}: measured closed/open PSD ratio per mode group (binned, with its "
           "band) beside the model for the loop's recorded rate, latency, gain and leak; 0 dB bandwidth and peak "
           "amplification marked, measured and modelled",
    "psd": "PSDs of loop {loop} per mode group, log-binned with their bands (the raw periodograms are in "
           "summary.json); noise floor and sigma_10 as flat PSDs; below, the closed-loop WFE integrated from f_min",
}


def _figures(pngs: Mapping[str, bytes], prefix: str) -> str:
    out = []
    for name, data in pngs.items():
        if not name.startswith(prefix):
            continue
        stem = name.rsplit(".", 1)[0]
        kind, _, loop = stem.partition("_")
        caption = FIGURE_CAPTIONS.get(kind, "{loop}").format(loop=loop) if loop else stem
        src = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
        out.append(f'<figure id="fig-{html.escape(stem)}"><img src="{src}" alt="{html.escape(name)}">'
                   f"<figcaption>{html.escape(name)}: {html.escape(caption)}</figcaption></figure>")
    return "".join(out)


def report_html(doc: Mapping, pngs: Mapping[str, bytes]) -> str:
    """The report page of one analysed run (see the module docstring)."""
    sc = doc.get("scenario") or {}
    run = doc.get("run") or {}
    title = f"WaveDriver run: {sc.get('scenario_name', 'scenario ?')}, seed {sc.get('seed', '?')}"
    meta = [f"bag <code>{html.escape(str(doc.get('bag', '')))}</code>",
            f"scenario <b>{html.escape(str(sc.get('scenario_name', '?')))}</b>, seed "
            f"<b data-key=\"scenario|seed\">{html.escape(str(sc.get('seed', '?')))}</b>, "
            f"{html.escape(fmt(sc.get('duration_s')))} s simulated, base rate "
            f"{html.escape(fmt(sc.get('base_rate_hz')))} Hz",
            f"code version that recorded the run: <code data-key=\"run|code_version\">"
            f"{html.escape(str(run.get('code_version') or 'not recorded in the bag'))}</code>; analysed with "
            f"<code data-key=\"run|analysis_code_version\">{html.escape(str(run.get('analysis_code_version', '?')))}"
            "</code> (wavedriver_sim.code_version)"]
    if run.get("skip_s"):
        meta.append(f"first {fmt(run['skip_s'])} s of every stream left out (--skip)")
    loop_notes = [f"{name}: {n}" for name, lp in doc.get("loops", {}).items() for n in lp.get("notes", [])]
    etf_notes = [f"{key}: {n}" for key, e in doc.get("etf", {}).items() for n in e.get("notes", [])]
    arch = [f"{k}: {v}" for k, v in (doc.get("architecture") or {}).items()]
    parts = [
        "<!DOCTYPE html><html lang=en><head><meta charset=utf-8>",
        f"<title>{html.escape(title)}</title><style>{CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        "<p class=meta>" + "<br>".join(meta) + "</p>",
        "<h2 id=loops>Loops against sigma_10</h2>",
        f"<p>{html.escape(doc.get('wfe_definition', ''))}. {html.escape(doc.get('global_piston_convention', ''))}.</p>",
        _loops_table(doc),
        "<h2 id=etf>Error transfer functions: measured vs model</h2>",
        f"<p>{html.escape(doc.get('etf_definition', ''))}.</p>",
        _etf_table(doc), _figures(pngs, "etf_"),
        "<h2 id=psd>Residual PSDs</h2>", _figures(pngs, "psd_"),
        "<h2 id=strokes>Strokes</h2>", f"<p>{html.escape(doc.get('stroke_definition', ''))}.</p>",
        _strokes_table(doc) if doc.get("strokes") else "<p>no corrector commands in the bag</p>",
        "<h2 id=sensors>Sensors</h2>", _sensors_table(doc) if doc.get("sensors") else "<p>no sensor noise measured</p>",
        "<h2 id=time>Time series and summary</h2>", _figures(pngs, "timeseries"), _figures(pngs, "summary"),
        "<h2 id=notes>Notes</h2>",
        "<h3>The loops, as inferred from the bag</h3>", _notes(arch),
        "<h3>Per loop</h3>", _notes(loop_notes), "<h3>Error transfer functions</h3>", _notes(etf_notes),
        "<h3>The run</h3>", _notes([*doc.get("notes", []), doc.get("global_piston_convention", "")]),
        "<h2 id=scenario>Scenario parameters</h2>", _scenario_table(sc),
        "</body></html>",
    ]
    return "\n".join(parts) + "\n"


def write_report(doc: Mapping, pngs: Mapping[str, bytes], path: Path) -> Path:
    """``report_html`` written to ``path`` atomically; the path."""
    write_text_atomic(path, report_html(doc, pngs))
    return path
