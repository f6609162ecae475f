"""Live Foxglove view: a Foxglove WebSocket server (``foxglove-sdk``) serving ROS 2 topics as
they are, CDR bytes on channels whose schema is the type's ``ros2msg`` text (as in the bags).

The server binds 127.0.0.1 unless told otherwise.  :func:`check_port_free` refuses a port
already in use (InputError naming it) so a launcher can call it before any node starts.
:func:`layout` is the shipped Foxglove layout (``config/foxglove_layout.json``).
"""
from __future__ import annotations

import errno
import socket
from typing import Any

from wavedriver_sim.errors import InputError

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
SERVER_NAME = "wavedriver"


def check_port_free(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> None:
    """InputError naming ``host:port`` if a WebSocket server could not listen there."""
    if not 0 <= port <= 65535:
        raise InputError(f"Foxglove port {port} is outside 0..65535")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise InputError(f"Foxglove host {host!r} does not resolve ({exc.strerror})") from None
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds: TIME_WAIT is no conflict
        try:
            probe.bind(address)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise InputError(f"Foxglove port {port} on {host} is already in use; choose another with "
                                 "--foxglove-port") from None
            raise InputError(f"cannot listen on {host}:{port} for Foxglove: {exc.strerror}") from None


class LiveServer:
    """A Foxglove WebSocket server with one channel per topic (its own SDK context).

    ``port`` 0 picks a free port (read it back from :attr:`port`).  Messages are logged with
    their ROS time (ns) as log time; :meth:`broadcast_time` tells the clients the current time.
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, name: str = SERVER_NAME):
        import foxglove
        from foxglove.websocket import Capability

        if port:
            check_port_free(host, port)
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context,
                                                 capabilities=[Capability.Time])
        except RuntimeError as exc:
            raise InputError(f"cannot start the Foxglove server on {host}:{port}: {exc}") from None
        self.host = host
        self._channels: dict[str, Any] = {}

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def add_channel(self, topic: str, msgtype: str, schema: str | None = None) -> None:
        """Advertise ``topic`` (CDR of ``msgtype``); schema: the ros2msg text (default: from the installed .msg)."""
        import foxglove

        if schema is None:
            from wavedriver_sim.graph.messages import message_definition
            schema = message_definition(msgtype)
        self._channels[topic] = foxglove.Channel(
            topic, message_encoding="cdr", context=self._context,
            schema=foxglove.Schema(name=msgtype, encoding="ros2msg", data=schema.encode()))

    @property
    def topics(self) -> list[str]:
        return list(self._channels)

    def log(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """Send one CDR message to the clients subscribed to ``topic``."""
        self._channels[topic].log(bytes(data), log_time=log_time_ns)

    def broadcast_time(self, t_ns: int) -> None:
        self._server.broadcast_time(t_ns)

    def stop(self) -> None:
        for channel in self._channels.values():
            channel.close()
        self._server.stop()


# ---- the shipped layout ------------------------------------------------------------------

def _plot(title: str, series: list[tuple[str, str]], y_label: str) -> dict:
    return {"title": title, "paths": [{"value": path, "enabled": True, "timestampMethod": "headerStamp",
                                       "label": label} for path, label in series],
            "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True, "legendDisplay": "floating",
            "isSynced": True, "xAxisVal": "timestamp", "yAxisLabel": y_label}


def _split(direction: str, first, second, percent: float = 50) -> dict:
    return {"first": first, "second": second, "direction": direction, "splitPercentage": percent}


def layout(n_segment_plots: int = 3) -> dict:
    """Foxglove layout (the app's "Import layout" JSON): one tab per mode group.

    Segment modes: residual, disturbance, LGS WFS measurement and HBDM command of the first
    ``n_segment_plots`` segment modes; tip/tilt/focus: NGS residual, PL WFS measurement and the
    LGS-minus-NGS offset; M1 loop: M1 error, metrology measurement and command; loop telemetry:
    measured and command rms of both loops.  Values in m rms (the wire unit).
    """
    segment = range(n_segment_plots)
    ttf = ("tip", "tilt", "focus")
    configs = {
        "Plot!segment_residual": _plot("Segment modes: residual", [
            (f"/telescope/residual.coefficients[{i}]", f"mode {i}") for i in segment], "m rms"),
        "Plot!segment_disturbance": _plot("Segment modes: disturbance", [
            (f"/telescope/disturbance.coefficients[{i}]", f"mode {i}") for i in segment], "m rms"),
        "Plot!segment_measurement": _plot("Segment modes: LGS WFS measurement and HBDM command", [
            *((f"/lgs_wfs/measurement.coefficients[{i}]", f"measured {i}") for i in segment),
            *((f"/hbdm/command.command[{i}]", f"command {i}") for i in segment)], "m rms"),
        "Plot!ttf_residual": _plot("Tip/tilt/focus: NGS residual", [
            (f"/telescope/ngs_residual.coefficients[{i}]", name) for i, name in enumerate(ttf)], "m rms"),
        "Plot!ttf_measurement": _plot("Tip/tilt/focus: PL WFS measurement and LGS offset", [
            *((f"/pl_wfs/measurement.coefficients[{i}]", f"PL {name}") for i, name in enumerate(ttf)),
            *((f"/lgs/state.tip_tilt_focus[{i}]", f"LGS {name}") for i, name in enumerate(ttf))], "m rms"),
        "Plot!m1_error": _plot("M1 loop: segment error", [
            (f"/telescope/m1_error.coefficients[{i}]", f"mode {i}") for i in segment], "m rms"),
        "Plot!m1_measurement": _plot("M1 loop: metrology measurement and command", [
            *((f"/m1/measurement.coefficients[{i}]", f"measured {i}") for i in segment),
            *((f"/m1/command.command[{i}]", f"command {i}") for i in segment)], "m rms"),
        "Plot!telemetry_measured": _plot("Loop telemetry: measured residual rms", [
            ("/m1/telemetry.measured_rms", "M1 loop"), ("/hbdm/telemetry.measured_rms", "HBDM loop")], "m rms"),
        "Plot!telemetry_command": _plot("Loop telemetry: command rms", [
            ("/m1/telemetry.command_rms", "M1 loop"), ("/hbdm/telemetry.command_rms", "HBDM loop")], "m rms"),
    }
    tabs = {"tabs": [
        {"title": "Segment modes", "layout": _split("column", "Plot!segment_residual",
                                                    _split("column", "Plot!segment_disturbance",
                                                           "Plot!segment_measurement"), 34)},
        {"title": "Tip/tilt/focus", "layout": _split("column", "Plot!ttf_residual", "Plot!ttf_measurement")},
        {"title": "M1 loop", "layout": _split("column", "Plot!m1_error", "Plot!m1_measurement")},
        {"title": "Loop telemetry", "layout": _split("column", "Plot!telemetry_measured", "Plot!telemetry_command")},
    ], "activeTabIdx": 0}
    configs["Tab!modes"] = tabs
    return {"configById": configs, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1.0}, "layout": "Tab!modes"}
