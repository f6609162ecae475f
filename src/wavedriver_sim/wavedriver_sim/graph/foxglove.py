"""Live Foxglove view: a Foxglove WebSocket server (``foxglove-sdk``) serving ROS 2 topics as
they are, CDR bytes on channels whose schema is the type's ``ros2msg`` text (as in the bags).

The server binds 127.0.0.1 unless told otherwise.  :func:`check_port_free` refuses a port
already in use (InputError naming it) so a launcher can call it before any node starts.
With a ``playback`` (a :class:`Playback`: ``wavedriver play``'s player) it offers the SDK's
playback-control capability over the player's time range: the Foxglove app's play, pause, seek and
speed controls reach :meth:`Playback.request`, and the reply is the player's state.  With
``connection_graph`` it offers the connection-graph capability; :meth:`LiveServer.publish_graph`
sends the graph (who publishes, subscribes, provides what) when it has changed.
:func:`layout` is the shipped Foxglove layout (``config/foxglove_layout.json``).
"""
from __future__ import annotations

import errno
import socket
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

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


class PlaybackState(Protocol):
    """A player's state as the server reports it (``wavedriver_sim.bag.play.PlayState``)."""

    status: str  # "playing", "paused" or "ended"
    time_ns: int
    speed: float
    did_seek: bool


class Playback(Protocol):
    """What the server's playback controls drive (``wavedriver_sim.bag.play.Player``)."""

    @property
    def time_range(self) -> tuple[int, int]: ...

    def request(self, play: bool | None = None, speed: float | None = None,
                seek_ns: int | None = None) -> PlaybackState: ...


def _playback_state(state: PlaybackState, request_id: str | None):
    from foxglove.websocket import PlaybackState as FoxgloveState
    from foxglove.websocket import PlaybackStatus

    status = {"playing": PlaybackStatus.Playing, "paused": PlaybackStatus.Paused,
              "ended": PlaybackStatus.Ended}[state.status]
    return FoxgloveState(status=status, current_time=int(state.time_ns), playback_speed=float(state.speed),
                         did_seek=bool(state.did_seek), request_id=request_id)


class _Listener:
    """The SDK's server listener: playback-control requests go to the player (from the server's thread)."""

    def __init__(self, playback: Playback):
        self.playback = playback

    def on_playback_control_request(self, request):
        from foxglove.websocket import PlaybackCommand

        state = self.playback.request(play=request.playback_command == PlaybackCommand.Play,
                                      speed=request.playback_speed, seek_ns=request.seek_time)
        return _playback_state(state, request.request_id)


class LiveServer:
    """A Foxglove WebSocket server with one channel per topic (its own SDK context).

    ``port`` 0 picks a free port (read it back from :attr:`port`).  Messages are logged with
    their ROS time (ns) as log time; :meth:`broadcast_time` tells the clients the current time.
    ``playback``: offer playback control of it (module docstring); ``connection_graph``: offer the graph.
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, name: str = SERVER_NAME, *,
                 playback: Playback | None = None, connection_graph: bool = False):
        import foxglove
        from foxglove.websocket import Capability

        if port:
            check_port_free(host, port)
        self._context = foxglove.Context()
        capabilities = [Capability.Time]
        extra: dict[str, Any] = {}
        if connection_graph:
            capabilities.append(Capability.ConnectionGraph)
        if playback is not None:
            capabilities.append(Capability.PlaybackControl)
            extra = {"playback_time_range": tuple(int(t) for t in playback.time_range),
                     "server_listener": _Listener(playback)}
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context,
                                                 capabilities=capabilities, **extra)
        except RuntimeError as exc:
            raise InputError(f"cannot start the Foxglove server on {host}:{port}: {exc}") from None
        self.host = host
        self._channels: dict[str, Any] = {}
        self._graph: tuple | None = None  # the connection graph last published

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

    def broadcast_playback(self, state: PlaybackState) -> None:
        """Tell the clients the player's state changed by itself (the end of the bag)."""
        self._server.broadcast_playback_state(_playback_state(state, None))

    def publish_graph(self, published: Mapping[str, Sequence[str]], subscribed: Mapping[str, Sequence[str]],
                      services: Mapping[str, Sequence[str]]) -> bool:
        """Publish the connection graph (topic -> publisher ids, topic -> subscriber ids, service -> provider
        ids) if it differs from the last one published; True if it was sent."""
        import foxglove

        key = tuple(tuple(sorted((k, tuple(sorted(v))) for k, v in m.items()))
                    for m in (published, subscribed, services))
        if key == self._graph:
            return False
        graph = foxglove.ConnectionGraph()
        for topic, ids in key[0]:
            graph.set_published_topic(topic, list(ids))
        for topic, ids in key[1]:
            graph.set_subscribed_topic(topic, list(ids))
        for service, ids in key[2]:
            graph.set_advertised_service(service, list(ids))
        self._server.publish_connection_graph(graph)
        self._graph = key
        return True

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


DIAGNOSTICS_TOPIC = "/diagnostics"
# The loops' divergence flags: (label, the loop node's diagnostics status name, the key) (graph/diagnostics.py)
DIVERGENCE_FLAGS = (("HBDM loop diverging", "hbdm_loop", "diverging"),
                    ("M1 loop diverging", "m1_metrology_loop", "diverging"))
RUN_STATES = (("0", "starting"), ("1", "running"), ("2", "complete"), ("3", "failed"))  # RunStatus.state


def _diagnostic_value(node: str, key: str) -> str:
    """The message path of one value of one node's diagnostics (a filter on the status name and the key)."""
    return f'{DIAGNOSTICS_TOPIC}.status[:]{{name=="{node}"}}.values[:]{{key=="{key}"}}.value'


def _transitions(title: str, series: list[tuple[str, str]]) -> dict:
    return {"title": title, "paths": [{"value": path, "label": label, "enabled": True,
                                       "timestampMethod": "receiveTime"} for path, label in series],
            "isSynced": True, "showPoints": True}


def layout(n_segment_plots: int = 3) -> dict:
    """Foxglove layout (the app's "Import layout" JSON): one tab per mode group, the run and its health.

    Segment modes: residual, disturbance, LGS WFS measurement and HBDM command of the first
    ``n_segment_plots`` segment modes; tip/tilt/focus: NGS residual, PL WFS measurement and the
    LGS-minus-NGS offset; M1 loop: M1 error, metrology measurement and command; loop telemetry:
    measured and command rms of both loops; HBDM stroke: the HBDM command (its position) of every mode at
    each frame and of the first segment modes, and its rms per telemetry window; run and diagnostics: a
    State Transitions panel of run_status (the telescope's and the recorder's) and the loops' divergence
    flags, the Diagnostics summary and the detail of one node.  Values in m rms (the wire unit).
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
        "Plot!hbdm_stroke_all": _plot("HBDM stroke: every mode's command at each frame", [
            ("/hbdm/command.command[:]", "all modes")], "m"),
        "Plot!hbdm_stroke_modes": _plot("HBDM stroke: segment modes", [
            (f"/hbdm/command.command[{i}]", f"mode {i}") for i in segment], "m"),
        "Plot!hbdm_stroke_rms": _plot("HBDM stroke: command rms per telemetry window", [
            ("/hbdm/telemetry.command_rms", "HBDM (modes in quadrature)")], "m rms"),
        "StateTransitions!run": _transitions("Run state and divergence flags", [
            ('/run_status{node=="/telescope"}.state', "telescope (0 starting, 1 running, 2 complete, 3 failed)"),
            ('/run_status{node=="/recorder"}.state', "recorder (2 complete, 3 failed)"),
            *((_diagnostic_value(node, key), label) for label, node, key in DIVERGENCE_FLAGS)]),
        "DiagnosticSummary!nodes": {"topicToRender": DIAGNOSTICS_TOPIC, "minLevel": 0, "pinnedIds": [],
                                    "hardwareIdFilter": "", "sortByLevel": True},
        "DiagnosticStatusPanel!detail": {"topicToRender": DIAGNOSTICS_TOPIC, "selectedHardwareId": "/",
                                         "selectedName": "hbdm_loop", "splitFraction": 0.5,
                                         "numericPrecision": 4},
    }
    tabs = {"tabs": [
        {"title": "Segment modes", "layout": _split("column", "Plot!segment_residual",
                                                    _split("column", "Plot!segment_disturbance",
                                                           "Plot!segment_measurement"), 34)},
        {"title": "Tip/tilt/focus", "layout": _split("column", "Plot!ttf_residual", "Plot!ttf_measurement")},
        {"title": "M1 loop", "layout": _split("column", "Plot!m1_error", "Plot!m1_measurement")},
        {"title": "Loop telemetry", "layout": _split("column", "Plot!telemetry_measured", "Plot!telemetry_command")},
        {"title": "HBDM stroke", "layout": _split("column", "Plot!hbdm_stroke_all",
                                                  _split("column", "Plot!hbdm_stroke_modes", "Plot!hbdm_stroke_rms"),
                                                  34)},
        {"title": "Run and diagnostics", "layout": _split("column", "StateTransitions!run",
                                                          _split("row", "DiagnosticSummary!nodes",
                                                                 "DiagnosticStatusPanel!detail"), 34)},
    ], "activeTabIdx": 0}
    configs["Tab!modes"] = tabs
    return {"configById": configs, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1.0}, "layout": "Tab!modes"}
