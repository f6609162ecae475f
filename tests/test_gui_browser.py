"""The gui in a real browser: headless Chromium loads the WebAgg page, a screenshot is taken, and
pressing on the Ts slider changes the output WFE shown in the page.

Chromium is driven through its DevTools protocol over a websocket (tornado's client: tornado is
already needed by matplotlib's WebAgg server).  Set WAVEDRIVER_SCREENSHOT_DIR to keep the PNGs.

Nothing here may reach beyond loopback.  Where the kernel allows it (root with CAP_SYS_ADMIN), the
gui server, Chromium and the DevTools client run in a network namespace of their own whose only
interface is ``lo``; elsewhere Chromium's own background traffic is switched off by its flags and
every host name it looks up, except 127.0.0.1, resolves to nothing.
"""
from __future__ import annotations

import asyncio
import base64
import ctypes
import errno
import fcntl
import ipaddress
import itertools
import json
import os
import re
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

from conftest import REPO, free_port

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.browser

# Flags that stop Chromium's own traffic: updates, sync, metrics, safe browsing, translation, media-router
# discovery (SSDP/mDNS), network-time queries; QUIC off; any host name but 127.0.0.1 fails to resolve.
CHROMIUM_QUIET = [
    "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--disable-quic",
    "--disable-default-apps", "--disable-domain-reliability", "--disable-extensions", "--disable-breakpad",
    "--disable-client-side-phishing-detection", "--safebrowsing-disable-auto-update", "--metrics-recording-only",
    "--no-pings", "--password-store=basic",
    "--disable-features=MediaRouter,DialMediaRouteProvider,OptimizationHints,Translate,NetworkTimeServiceQuerying,"
    "AutofillServerCommunication,CertificateTransparencyComponentUpdater,InterestFeedContentSuggestions",
    "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1",
]

CLONE_NEWNET = 0x40000000                 # <sched.h>
SIOCGIFFLAGS, SIOCSIFFLAGS = 0x8913, 0x8914  # <linux/sockios.h>
IFF_UP = 0x1
IFREQ = "16sH22x"                         # struct ifreq: name, flags (40 bytes on Linux)


def enter_loopback_only_namespace() -> None:
    """Move the calling thread into a new network namespace and bring its ``lo`` up.

    Namespaces belong to threads: the rest of the process stays where it was, and every process
    this thread starts afterwards inherits the new namespace.  Raises OSError (EPERM without
    CAP_SYS_ADMIN)."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"unshare(CLONE_NEWNET): {os.strerror(err)}")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        _, flags = struct.unpack(IFREQ, fcntl.ioctl(s, SIOCGIFFLAGS, struct.pack(IFREQ, b"lo", 0)))
        fcntl.ioctl(s, SIOCSIFFLAGS, struct.pack(IFREQ, b"lo", flags | IFF_UP))


def run_isolated(fn):
    """``fn()`` in a thread of its own inside a loopback-only network namespace.

    Returns (result, None), or (result, reason) after running ``fn`` here in this process's own
    namespace when the kernel refuses a new one."""
    outcome: dict = {}

    def target():
        try:
            enter_loopback_only_namespace()
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.EINVAL, errno.ENOSYS):
                outcome["error"] = exc
                return
            outcome["reason"] = f"no network namespace ({exc}); Chromium's flags keep it quiet instead"
        try:
            outcome["value"] = fn()
        except BaseException as exc:  # re-raised in the caller's thread
            outcome["error"] = exc

    thread = threading.Thread(target=target, name="loopback-netns")
    thread.start()
    thread.join()
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"], outcome.get("reason")


def interfaces(pid: int | str) -> set[str]:
    """Names of the network interfaces in the namespace of process (or ``self``/``thread-self``) ``pid``."""
    lines = Path(f"/proc/{pid}/net/dev").read_text().splitlines()[2:]
    return {line.split(":")[0].strip() for line in lines if ":" in line}


def descendants(pid: int) -> list[int]:
    """``pid`` and every live process below it (Chromium's renderer, GPU and network-service processes)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = [], [pid]
    while todo:
        p = todo.pop()
        found.append(p)
        todo.extend(children.get(p, []))
    return found


def listening_addresses(pid: int, port: int) -> list[ipaddress.IPv4Address | ipaddress.IPv6Address]:
    """Local addresses of the TCP sockets listening on ``port`` in process ``pid``'s namespace."""
    found = []
    for table, width in (("tcp", 8), ("tcp6", 32)):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr_hex, port_hex = local.split(":")
            if state != "0A" or int(port_hex, 16) != port:  # 0A: TCP_LISTEN
                continue
            raw = bytes.fromhex(addr_hex)  # 32-bit words in host (little-endian) order
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, width // 2, 4))
            found.append(ipaddress.ip_address(raw))
    return found


def _wait_http(url: str, timeout: float, server: subprocess.Popen) -> None:
    """Wait for the gui server to answer; fail at once, with its output, if it exited."""
    end = time.monotonic() + timeout
    while True:
        if server.poll() is not None:
            pytest.fail(f"gui server exited with {server.returncode}: {server.stdout.read()}")
        try:
            with urllib.request.urlopen(url, timeout=1.0):
                return
        except OSError:
            if time.monotonic() > end:
                raise
            time.sleep(0.1)


class DevTools:
    """Minimal Chrome DevTools Protocol client for one page target."""

    def __init__(self, ws):
        self.ws = ws
        self.ids = itertools.count(1)

    @classmethod
    async def connect(cls, debug_port: int, timeout: float = 10.0) -> "DevTools":
        from tornado.websocket import websocket_connect

        end = time.monotonic() + timeout
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{debug_port}/json/list", timeout=1.0) as r:
                    pages = [t for t in json.load(r) if t["type"] == "page"]
                if pages:
                    break
            except OSError:
                pass
            if time.monotonic() > end:
                raise TimeoutError("no DevTools page target")
            await asyncio.sleep(0.1)
        return cls(await websocket_connect(pages[0]["webSocketDebuggerUrl"], max_message_size=64 << 20))

    async def call(self, method: str, **params):
        msg_id = next(self.ids)
        await self.ws.write_message(json.dumps({"id": msg_id, "method": method, "params": params}))
        while True:
            msg = json.loads(await self.ws.read_message())
            if msg.get("id") == msg_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]

    async def evaluate(self, expression: str):
        r = await self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return r["result"].get("value")

    async def wait_for(self, expression: str, predicate, timeout: float, settle: int = 1):
        """Poll ``expression`` until ``predicate`` holds for ``settle`` equal successive values."""
        end = time.monotonic() + timeout
        seen = []
        while True:
            value = await self.evaluate(expression)
            seen = (seen + [value])[-settle:] if predicate(value) else []
            if len(seen) == settle and all(v == value for v in seen):
                return value
            if time.monotonic() > end:
                raise TimeoutError(f"{expression!r} last gave {value!r}")
            await asyncio.sleep(0.1)

    async def screenshot(self, path: Path, predicate=lambda png: True, timeout: float = 10.0) -> bytes:
        """PNG of the viewport once ``predicate(png)`` holds and two successive captures agree
        (the compositor of a loaded headless browser can lag the canvas by a few frames)."""
        end = time.monotonic() + timeout
        last = None
        while True:
            data = base64.b64decode((await self.call("Page.captureScreenshot", format="png"))["data"])
            if predicate(data) and data == last:
                path.write_bytes(data)
                return data
            if time.monotonic() > end:
                path.write_bytes(data)
                raise TimeoutError(f"screenshot condition not met, see {path}")
            last = data
            await asyncio.sleep(0.2)

    async def click(self, x: float, y: float) -> None:
        for kind in ("mousePressed", "mouseReleased"):
            await self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)


HEADER = "(document.querySelector('.ui-dialog-title') || {}).textContent || ''"
DRAWN = ("(() => { const c = document.querySelector('canvas.mpl-canvas'); if (!c || !c.width) return 0;"
         " const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0;"
         " for (let i = 0; i < d.length; i += 4 * 97) if (d[i + 3] > 0 && d[i] < 200) n++; return n; })()")
CANVAS_RECT = ("(() => { const c = document.querySelector('canvas.mpl-canvas'); if (!c) return null;"
               " const r = c.getBoundingClientRect(); return [r.left, r.top, r.width, r.height]; })()")


def _wfe(title: str) -> float:
    m = re.search(r"\(([0-9.]+), grid\)", title)
    assert m, title
    return float(m.group(1))


def _gui_env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(REPO / "src" / p) for p in ("wavedriver_sim", "wavedriver_wfs", "wavedriver_control")]
        + [os.environ.get("PYTHONPATH", "")]))


def _drive_gui(profile: Path, shots: Path) -> dict:
    """Start the gui server and headless Chromium, press the Ts slider; what the page and /proc showed."""
    from wavedriver_control.cli.gui import SLIDERS, slider_rect

    port, debug_port = free_port(), free_port()
    env = _gui_env()
    # default --address: the test checks what the gui binds when the user says nothing
    server = subprocess.Popen([sys.executable, "-m", "wavedriver_sim.cli", "gui", "--no-browser", "--port", str(port)],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    browser = None
    try:
        _wait_http(f"http://127.0.0.1:{port}/", timeout=15.0, server=server)
        browser = subprocess.Popen(
            [CHROMIUM, *CHROMIUM_QUIET, f"--user-data-dir={profile}", f"--remote-debugging-port={debug_port}",
             "--window-size=1600,1100", f"http://127.0.0.1:{port}/"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

        async def scenario():
            cdp = await DevTools.connect(debug_port)
            try:
                before = await cdp.wait_for(HEADER, lambda t: bool(t) and "output WFE" in t, timeout=15.0)
                left, top, width, height = await cdp.wait_for(CANVAS_RECT, lambda r: r and r[2] > 100, 10.0)
                drawn = await cdp.wait_for(DRAWN, lambda n: n > 500, 15.0, settle=3)  # first frame drawn
                png1 = await cdp.screenshot(shots / "gui_before.png", lambda png: len(png) > 50_000)
                # press on the Ts slider at 90 % of its log range (1e-4 .. 1 s): Ts = 0.4 s, a slower loop
                i = [s.field for s in SLIDERS].index("ts")
                sx, sy, sw, sh = slider_rect(i)
                # under load the page may take the first press before its figure socket is live: press again
                # (at the same place, so the same Ts) until the title changes, at most three times
                for attempt in range(3):
                    await cdp.click(left + (sx + 0.9 * sw) * width, top + (1 - (sy + sh / 2)) * height)
                    try:
                        after = await cdp.wait_for(HEADER, lambda t: t and t != before and "output WFE" in t, 8.0)
                        break
                    except TimeoutError:
                        if attempt == 2:
                            raise
                await cdp.wait_for(DRAWN, lambda n: n != drawn, 10.0, settle=3)      # new frame drawn
                png2 = await cdp.screenshot(shots / "gui_after.png", lambda png: len(png) > 50_000 and png != png1)
                return before, after, png1, png2
            finally:
                cdp.ws.close()

        before, after, png1, png2 = asyncio.run(asyncio.wait_for(scenario(), timeout=70.0))
        # while everything still runs: every Chromium process, the server and this thread (the client)
        namespaces = {f"chromium[{p}]": interfaces(p) for p in descendants(browser.pid)}
        namespaces[f"gui server[{server.pid}]"] = interfaces(server.pid)
        namespaces["devtools client"] = interfaces("thread-self")
        return {"before": before, "after": after, "png1": png1, "png2": png2, "namespaces": namespaces,
                "chromium_processes": len(descendants(browser.pid)),
                "listening": listening_addresses(server.pid, port)}
    finally:
        for proc in (browser, server):
            if proc is not None:
                stop_process(proc)


def stop_process(proc: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL if it has not exited within 5 s."""
    proc.terminate()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()


@pytest.fixture(scope="module")
def gui_run(tmp_path_factory):
    """One browser session for the module's tests, in a loopback-only namespace where possible."""
    if CHROMIUM is None:
        pytest.skip("chromium not installed (apt-get install chromium)")
    tmp = tmp_path_factory.mktemp("gui")
    shots = Path(os.environ.get("WAVEDRIVER_SCREENSHOT_DIR", tmp))
    result, no_namespace_reason = run_isolated(lambda: _drive_gui(tmp / "profile", shots))
    return dict(result, no_namespace_reason=no_namespace_reason)


def test_gui_in_headless_chromium(gui_run):
    before, after, png1, png2 = (gui_run[k] for k in ("before", "after", "png1", "png2"))
    assert round(_wfe(before)) == 64                      # paper defaults in the page header
    assert _wfe(after) > _wfe(before) + 1.0               # slower loop: larger residual
    assert png1[:8] == b"\x89PNG\r\n\x1a\n" and len(png1) > 50_000 and png1 != png2


def test_gui_server_listens_on_loopback_only(gui_run):
    """Started without --address, the gui listens on a loopback address and nowhere else."""
    assert gui_run["listening"], "no listening socket found for the gui's port"
    assert all(addr.is_loopback for addr in gui_run["listening"]), gui_run["listening"]


def test_browser_namespace_has_no_interface_but_loopback(gui_run):
    """Chromium (every one of its processes), the gui server and the DevTools client see only ``lo``."""
    if gui_run["no_namespace_reason"]:
        pytest.skip(gui_run["no_namespace_reason"])
    assert gui_run["chromium_processes"] >= 2              # the browser and at least its renderer
    assert {name: ifaces for name, ifaces in gui_run["namespaces"].items() if ifaces != {"lo"}} == {}


def _open_browser_and_fetch(tmp_path: Path) -> tuple[str, int]:
    """Start ``wavedriver gui`` with a stand-in browser (``$BROWSER``) that records the URL it is given."""
    record = tmp_path / "opened_url"
    fake_browser = tmp_path / "fake_browser"
    fake_browser.write_text(f"#!/bin/sh\necho \"$1\" > {record}\n")
    fake_browser.chmod(0o755)
    port = free_port()
    server = subprocess.Popen([sys.executable, "-m", "wavedriver_sim.cli", "gui", "--port", str(port)],
                              env=dict(_gui_env(), BROWSER=str(fake_browser)),
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        end = time.monotonic() + 15.0
        while not (record.exists() and record.read_text().strip()):
            if server.poll() is not None or time.monotonic() > end:
                pytest.fail(f"no browser opened; gui exited with {server.poll()}: {server.stdout.read()}")
            time.sleep(0.1)
        url = record.read_text().strip()
        with urllib.request.urlopen(url, timeout=5.0) as page:
            return url, page.status
    finally:
        server.terminate()
        server.wait(timeout=5)


def test_gui_opens_the_browser_on_its_loopback_url(tmp_path):
    """Without --no-browser the gui hands the browser an IP-literal loopback URL that serves the page."""
    (url, status), _ = run_isolated(lambda: _open_browser_and_fetch(tmp_path))
    host = urllib.parse.urlsplit(url).hostname
    assert ipaddress.ip_address(host).is_loopback and status == 200, (url, status)


def test_browser_url_for_a_wildcard_address_is_loopback():
    from wavedriver_control.cli.gui import browser_url

    for wildcard, loopback in (("0.0.0.0", "127.0.0.1"), ("::", "::1")):
        assert ipaddress.ip_address(urllib.parse.urlsplit(browser_url(wildcard, 8988)).hostname) == \
            ipaddress.ip_address(loopback)
    assert urllib.parse.urlsplit(browser_url("::1", 8988)).port == 8988
