"""``wavedriver gui``: the interactive 1D error-budget explorer in a web browser.

matplotlib's WebAgg backend (tornado) serves the figure on a local address; the three panels of
:mod:`wavedriver_control.cli.budget_plot` are redrawn with the ``grid`` optimiser whenever a slider
moves (one evaluation takes a few ms).  Slider ranges are the reference GUI's; Ts, tau, the input
WFE and f0 move on log scales (the value shown is the physical one).  The output WFE is shown in
the figure title and in the page's figure header (the WebAgg "window title").

The server listens on 127.0.0.1 unless ``--address`` says otherwise, and the page it serves loads
nothing from elsewhere.  The browser is pointed at a loopback IP literal (127.0.0.1 or ::1, also
when the server listens on a wildcard address), so opening it needs no name lookup and no other host.
"""
from __future__ import annotations

import argparse
import ipaddress
import math
from dataclasses import dataclass

from wavedriver_control.cli.budget_plot import draw_budget, make_panels, title_text
from wavedriver_control.model.budget import BudgetParams, BudgetResult, optimize
from wavedriver_sim.errors import InputError

FIGSIZE_IN = (15.0, 9.0)
DPI = 100
PANELS_BOTTOM, PANELS_TOP = 0.42, 0.88


@dataclass(frozen=True)
class SliderSpec:
    """One slider: BudgetParams field, label, range (physical units), log scale, display format."""

    field: str
    label: str
    vmin: float
    vmax: float
    log: bool
    fmt: str


SLIDERS = (
    SliderSpec("ts", "T$_s$ (s)", 1e-4, 1.0, True, "{:.3g} s"),
    SliderSpec("tau", "$\\tau$ (s)", 1e-4, 0.1, True, "{:.3g} s"),
    SliderSpec("wfe_in_pm", "input WFE (pm rms)", 1.0, 1000.0, True, "{:.3g} pm"),
    SliderSpec("f0", "f$_0$ (Hz)", 1.0 / 1800.0, 10.0, True, "{:.3g} Hz"),
    SliderSpec("alpha", "$\\alpha$ (power law)", -4.0, -1.0, False, "{:.2f}"),
    SliderSpec("mv", "source V mag", -15.0, 7.0, False, "{:.1f}"),
    SliderSpec("beta", "$\\beta$ (WFS sensitivity)", 0.01, 0.5, False, "{:.3f}"),
)


def slider_rect(index: int) -> tuple[float, float, float, float]:
    """(left, bottom, width, height) of slider ``index`` in figure fractions."""
    return (0.22, 0.33 - 0.045 * index, 0.6, 0.03)


class Explorer:
    """The figure, its panels and sliders, and the update logic (usable with any canvas)."""

    def __init__(self, fig, params: BudgetParams = BudgetParams()):
        from matplotlib.widgets import Slider

        self.fig = fig
        self.panels = make_panels(fig, bottom=PANELS_BOTTOM, top=PANELS_TOP)
        self.sliders = {}
        for i, spec in enumerate(SLIDERS):
            ax = fig.add_axes(slider_rect(i))
            value = getattr(params, spec.field)
            lo, hi, v = ((math.log10(spec.vmin), math.log10(spec.vmax), math.log10(value)) if spec.log
                         else (spec.vmin, spec.vmax, value))
            s = Slider(ax, spec.label, lo, hi, valinit=min(max(v, lo), hi))
            s.on_changed(self._on_change)
            self.sliders[spec.field] = s
        self.result: BudgetResult | None = None  # the last successful optimisation
        self.update()

    def params(self) -> BudgetParams:
        """Current slider values as BudgetParams (raises InputError if out of range)."""
        values = {}
        for spec in SLIDERS:
            v = self.sliders[spec.field].val
            values[spec.field] = 10.0**v if spec.log else v
        return BudgetParams(**values)

    def _on_change(self, _value) -> None:
        self.update()
        self.fig.canvas.draw_idle()

    def update(self) -> str:
        """Re-optimise and redraw; returns the title text."""
        for spec in SLIDERS:
            s = self.sliders[spec.field]
            s.valtext.set_text(spec.fmt.format(10.0**s.val if spec.log else s.val))
        try:
            self.result = optimize(self.params(), "grid")
            draw_budget(self.panels, self.result)
            title = title_text(self.result)
        except InputError as exc:
            title = f"invalid input: {exc}"
            self.fig.suptitle(title, fontsize=14)
        manager = getattr(self.fig.canvas, "manager", None)
        if manager is not None:
            manager.set_window_title(title)
        return title


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=8988, help="local port to serve on (default 8988)")
    parser.add_argument("--no-browser", action="store_true", help="do not open a web browser; print the URL")
    parser.add_argument("--address", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1, this machine only; 0.0.0.0 or :: "
                             "make the explorer reachable from other machines)")


def browser_url(address: str, port: int) -> str:
    """The URL a browser on this machine opens; a wildcard address (0.0.0.0, ::) becomes loopback."""
    try:
        ip = ipaddress.ip_address(address)
    except ValueError:  # a host name the user chose
        return f"http://{address}:{port}/"
    if ip.is_unspecified:
        ip = ipaddress.ip_address("::1" if ip.version == 6 else "127.0.0.1")
    return f"http://[{ip}]:{port}/" if ip.version == 6 else f"http://{ip}:{port}/"


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.port <= 65535:
        raise InputError(f"--port must be in [1, 65535], got {args.port}")
    import matplotlib

    try:
        import tornado  # noqa: F401  (WebAgg's server)
    except ModuleNotFoundError as exc:
        raise InputError("the gui needs the 'tornado' package (matplotlib's WebAgg server)") from exc
    matplotlib.use("webagg", force=True)
    matplotlib.rcParams.update({"webagg.port": args.port, "webagg.port_retries": 1,
                                "webagg.address": args.address, "webagg.open_in_browser": False})
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_webagg import WebAggApplication

    fig = plt.figure(figsize=FIGSIZE_IN, dpi=DPI)
    explorer = Explorer(fig)
    try:
        WebAggApplication.initialize()  # listens on address:port (WebAgg leaves SystemExit if the port is taken)
    except (OSError, SystemExit) as exc:
        raise InputError(f"cannot listen on --address {args.address} --port {args.port}: {exc}") from exc
    url = browser_url(args.address, args.port)
    print(f"wavedriver gui: {explorer.fig.canvas.manager.get_window_title()}", flush=True)
    print(f"wavedriver gui: serving on {args.address} port {args.port}, open {url}", flush=True)
    if not args.no_browser:
        import webbrowser

        if not webbrowser.open(url):
            print("wavedriver gui: no web browser found; open the URL above", flush=True)
    WebAggApplication.start()
    return 0
