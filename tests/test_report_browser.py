"""``analyze --report`` as a reader sees it: report.html of a simulated integrator loop's bag (tests/loop_bags.py),
opened in headless Chromium (Debian's ``chromium``) through its DevTools protocol, in a loopback-only network
namespace where the kernel allows it (the helpers of test_gui_browser.py).

Checked in the rendered page: every figure loaded (decoded, with its size), nothing fetched (the page is one
file: figures as data URIs), and every number of its tables is the JSON's (each cell names its JSON path and
value; its text is that value as the report formats it).  Set WAVEDRIVER_SCREENSHOT_DIR to keep a screenshot.
"""
from __future__ import annotations

import asyncio
import json
import os
import subprocess
from pathlib import Path

import pytest

from conftest import free_port
from loop_bags import loop_bag, simulated_loop
from test_gui_browser import (
    CHROMIUM,
    CHROMIUM_QUIET,
    DevTools,
    descendants,
    interfaces,
    run_isolated,
    stop_process,
)
from wavedriver_sim.bag.report import fmt
from wavedriver_sim.cli.main import main as cli_main

pytestmark = pytest.mark.browser

IMAGES = ("[...document.images].map(i => ({alt: i.alt, complete: i.complete, width: i.naturalWidth, "
          "height: i.naturalHeight, data: i.src.startsWith('data:image/png;base64,')}))")
CELLS = ("[...document.querySelectorAll('[data-key]')].map(c => ({key: c.dataset.key, "
         "value: c.dataset.value === undefined ? null : c.dataset.value, text: c.textContent.trim(), "
         "tag: c.tagName}))")
RESOURCES = "performance.getEntriesByType('resource').map(r => r.name)"
READY = ("location.protocol === 'file:' && document.readyState === 'complete' && document.images.length > 0 && "
         "[...document.images].every(i => i.complete)")


def _open_report(report: Path, profile: Path, shots: Path) -> dict:
    debug_port = free_port()
    browser = subprocess.Popen([CHROMIUM, *CHROMIUM_QUIET, f"--user-data-dir={profile}",
                                f"--remote-debugging-port={debug_port}", "--window-size=1500,1200",
                                "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        async def read_page():
            cdp = await DevTools.connect(debug_port, timeout=20.0)
            try:
                await cdp.call("Page.navigate", url=report.as_uri())
                await cdp.wait_for(READY, lambda ready: ready is True, timeout=20.0)
                out = {"images": await cdp.evaluate(IMAGES), "cells": await cdp.evaluate(CELLS),
                       "resources": await cdp.evaluate(RESOURCES), "title": await cdp.evaluate("document.title")}
                await cdp.screenshot(shots / "report.png", lambda png: len(png) > 20_000)
                return out
            finally:
                cdp.ws.close()

        page = asyncio.run(asyncio.wait_for(read_page(), timeout=60.0))
        page["namespaces"] = {f"chromium[{p}]": interfaces(p) for p in descendants(browser.pid)}
        return page
    finally:
        stop_process(browser)


@pytest.fixture(scope="module")
def report_page(tmp_path_factory):
    if CHROMIUM is None:
        pytest.skip("chromium not installed (apt-get install chromium)")
    tmp = tmp_path_factory.mktemp("report")
    loop_bag(tmp / "bag", simulated_loop(n_frames=2000))
    assert cli_main(["analyze", str(tmp / "bag"), "--out", str(tmp / "out"), "--report", "--no-plots"]) == 0
    assert sorted(p.name for p in (tmp / "out").iterdir()) == ["report.html", "summary.json"]  # no PNG files
    doc = json.loads((tmp / "out" / "summary.json").read_text())
    shots = Path(os.environ.get("WAVEDRIVER_SCREENSHOT_DIR", tmp))
    page, no_namespace_reason = run_isolated(lambda: _open_report(tmp / "out" / "report.html", tmp / "profile",
                                                                  shots))
    return doc, page, no_namespace_reason


def _at(doc: dict, key: str):
    node = doc
    for part in key.split("|"):
        node = node[part]
    return node


def test_the_figures_load(report_page):
    _, page, _ = report_page
    names = [i["alt"] for i in page["images"]]
    assert names == ["etf_hbdm.png", "psd_hbdm.png", "timeseries.png", "summary.png"]
    for image in page["images"]:
        assert image["complete"] and image["data"] and image["width"] > 600 and image["height"] > 300, image
    assert page["resources"] == []  # one self-contained file: nothing else fetched
    assert page["title"] == "WaveDriver run: loop-sim, seed 4"


def test_the_tables_hold_the_json_numbers(report_page):
    doc, page, _ = report_page
    cells = [c for c in page["cells"] if c["tag"] == "TD" and c["value"] is not None]
    keys = {c["key"] for c in cells}
    for needed in ("loops|hbdm|groups|segment|closed_loop_wfe_pm", "loops|hbdm|groups|segment|open_loop_wfe_pm",
                   "loops|hbdm|groups|segment|sigma_n_pm", "loops|hbdm|requirement_band|segment|closed_loop_wfe_pm",
                   "etf|hbdm/segment|measured|bandwidth_hz", "etf|hbdm/segment|modelled|bandwidth_hz",
                   "etf|hbdm/segment|measured|peak|db", "etf|hbdm/segment|modelled|peak|db",
                   "etf|hbdm/segment|modelled|time_domain|loop_mismatch", "strokes|hbdm|rms_pm"):
        assert needed in keys, needed
    for c in cells:
        value = _at(doc, c["key"])
        assert json.loads(c["value"]) == value, c
        digits = 2 if "time_domain" in c["key"] else 4
        assert c["text"].split(" ")[0] == fmt(value, digits), c
    seed = next(c for c in page["cells"] if c["key"] == "scenario|seed" and c["tag"] == "B")
    assert seed["text"] == str(doc["scenario"]["seed"])
    version = next(c for c in page["cells"] if c["key"] == "run|analysis_code_version")
    assert version["text"] == doc["run"]["analysis_code_version"]


def test_the_browser_saw_only_loopback(report_page):
    _, page, no_namespace_reason = report_page
    if no_namespace_reason:
        pytest.skip(no_namespace_reason)
    assert {name: i for name, i in page["namespaces"].items() if i != {"lo"}} == {}
