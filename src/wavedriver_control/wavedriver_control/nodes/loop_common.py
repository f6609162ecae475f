"""What both loop nodes share: controller parameters, command and telemetry messages.

The controller itself is :class:`wavedriver_control.controllers.loop.LoopController` (no ROS);
``controller`` selects its kind.  Telemetry (LoopTelemetry): ``controller_type`` is the controller
in the loop now ('integrator' during the LQG's identification); ``gain``/``leak`` are
:meth:`~wavedriver_control.controllers.loop.LoopController.telemetry_gains` of each of the loop's
controllers in command order (the HBDM: segment modes, then tip/tilt/focus).  ``gain``/``leak``
(and ``ttf_gain``/``ttf_leak``) are the parameters a loop takes at run time.

Diagnostics (:func:`controller_values`): each controller's kind, gain and leak (one value when every mode has the
same, else min..max), and the divergence flag of :mod:`wavedriver_control.controllers.divergence`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from wavedriver_control.controllers import KINDS
from wavedriver_control.controllers.divergence import DivergenceWatch
from wavedriver_control.controllers.loop import LoopController, load_nn, loop_timing
from wavedriver_control.model.loop_defaults import DESIGN_INPUTS, NODE_DEFAULTS
from wavedriver_sim.errors import InputError, require
from wavedriver_sim.graph import diagnostics, messages
from wavedriver_sim.graph.params import Param

ActuatorCommand = messages.MessageType("wavedriver_msgs/msg/ActuatorCommand")
LoopTelemetry = messages.MessageType("wavedriver_msgs/msg/LoopTelemetry")

__all__ = ["IDENTIFY_FRAMES", "ActuatorCommand", "DivergenceWatch", "FileParam", "LoopController", "TelemetryWindow",
           "command_msg", "controller_params", "controller_values", "load_nn", "loop_timing", "runtime_gains",
           "stamp_ns_of"]


class FileParam(Param):
    """A path parameter: empty (unused) or an existing file; checked before any node starts, made absolute."""

    def check(self, value, node):
        value = super().check(value, node)
        if value == "":
            return value
        path = Path(value).expanduser()
        if not path.is_file():
            raise InputError(f"{node}.{self.name}: file not found: {value}")
        return str(path.resolve())


def controller_params(loop: str, prefix: str = "", what: str = "") -> tuple[Param, ...]:
    """The controller parameters of one (sub-)loop; ``prefix`` names them (e.g. 'ttf_').

    ``loop``: its key in :data:`wavedriver_control.model.loop_defaults.NODE_DEFAULTS`, whose (gain, leak)
    are the defaults: the 1D optimum for that loop in the default scenario.
    """
    gain, leak = NODE_DEFAULTS[loop]
    design = DESIGN_INPUTS[loop]
    origin = (f"default: the 1D optimum at {design.rate_hz:g} Hz for {design.noise_pm:g} pm noise per frame and "
              f"{design.wfe_in_pm:g} pm input (f0 {design.f0_hz:g} Hz, alpha {design.alpha:g}), see "
              "python -m wavedriver_control.studies.loop_defaults")
    return (
        Param(prefix + "controller", "integrator",
              f"{what}controller type: integrator (gain, leak); lqg (integrator for identify_frames frames, "
              f"then LQG-AR(2) identified on the pseudo-open-loop data); nn (MLP weights from {prefix}nn_weights)",
              choices=KINDS),
        Param(prefix + "gain", gain, f"{what}integrator gain (per frame); also the LQG's identification phase; "
              f"{origin}", 0.0, 2.0),
        Param(prefix + "leak", leak, f"{what}integrator leak (1 = pure integrator); {origin}", 0.0, 1.0),
        FileParam(prefix + "nn_weights", "", f"{what}NN controller weights (file written by NNController.save, "
                  f"e.g. by 'wavedriver controllers --out DIR'); needed when {prefix}controller is nn"),
    )


IDENTIFY_FRAMES = Param("identify_frames", 300, "LQG: frames of integrator telemetry (pseudo-open-loop data) used "
                        "to identify the AR(2) models before switching (each sub-loop counts its own frames)",
                        20, 1_000_000)


def stamp_ns_of(msg) -> int:
    """The header stamp of ``msg``, ns of simulated time."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def command_msg(stamp_ns: int, actuator: int, frame: int, basis: str, command: np.ndarray):
    """An ActuatorCommand stamped ``stamp_ns`` ns of simulated time."""
    return ActuatorCommand(header=messages.header(stamp_ns), actuator=actuator, frame=frame, basis=basis, first_mode=0,
                           command=messages.float64s(command))


class TelemetryWindow:
    """LoopTelemetry once every ``every`` loop frames, summarising them (rms over the frames).

    ``controllers``: the loop's controllers in command order; the first names the controller type.
    """

    def __init__(self, loop_id: str, controllers: list[LoopController], rate_hz: float, every: int):
        self.loop_id, self.controllers, self.rate_hz, self.every = loop_id, controllers, rate_hz, every
        self._reset()

    def _reset(self) -> None:
        self._n, self._measured_sq, self._command_sq = 0, 0.0, 0.0

    def add(self, stamp_ns: int, frame: int, measured: np.ndarray, command: np.ndarray):
        """Account loop frame ``frame`` (ending at ``stamp_ns`` ns of simulated time); the LoopTelemetry
        message when it closes a window, else None."""
        self._n += 1
        self._measured_sq += float(measured @ measured)
        self._command_sq += float(command @ command)
        if (frame + 1) % self.every:
            return None
        gain, leak = [], []
        for controller in self.controllers:
            g, lk = controller.telemetry_gains()
            gain += g
            leak += lk
        msg = LoopTelemetry(header=messages.header(stamp_ns), loop_id=self.loop_id,
                            controller_type=self.controllers[0].kind, frame=frame, n_frames=self._n,
                            rate_hz=self.rate_hz,
                            gain=messages.float64s(gain), leak=messages.float64s(leak),
                            measured_rms=float(np.sqrt(self._measured_sq / self._n)),
                            command_rms=float(np.sqrt(self._command_sq / self._n)))
        self._reset()
        return msg



def runtime_gains(values: dict, controllers: dict[str, LoopController]) -> None:
    """Apply run-time ``{prefix}gain`` / ``{prefix}leak`` changes to the controller of each prefix.

    ``controllers``: parameter prefix ('' or 'ttf_') -> controller.  InputError if a controller is
    not an integrator now (nothing is changed then).
    """
    changes = {}
    for prefix, ctrl in controllers.items():
        gain, leak = values.get(prefix + "gain"), values.get(prefix + "leak")
        if gain is not None or leak is not None:
            require(ctrl.active.kind == "integrator", f"{ctrl.name}: {prefix}gain and {prefix}leak belong to the "
                    f"integrator; the loop now runs the {ctrl.active.kind}")
            changes[prefix] = (gain, leak)
    for prefix, (gain, leak) in changes.items():
        controllers[prefix].set_integrator(gain, leak)


def controller_values(controller: LoopController, watch: DivergenceWatch, prefix: str = "") -> list[tuple[str, object]]:
    """Diagnostics of one (sub-)loop, closing its divergence window: controller kind, gain, leak, diverging and
    the measured residual's rms over the window (pm, per mode)."""
    gain, leak = controller.telemetry_gains()
    diverging = watch.check()
    return [(prefix + "controller", controller.kind), (prefix + "gain", diagnostics.spread(gain)),
            (prefix + "leak", diagnostics.spread(leak)), (prefix + "diverging", diverging),
            (prefix + "measured_rms_pm", 1e12 * watch.last)]
