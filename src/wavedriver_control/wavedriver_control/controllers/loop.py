"""The controller a loop node drives: integrator, integrator-then-LQG switch, or NN weights (no ROS).

:class:`LoopController` is the thin adapter between a loop and the controllers library
(:mod:`wavedriver_control.controllers`).  ``kind`` selects

* ``integrator``: :class:`~wavedriver_control.controllers.integrator.LeakyIntegrator` (gain, leak);
* ``lqg``: the integrator runs for ``identify_frames`` frames while the adapter records the
  pseudo-open-loop (POL) data; then the per-mode AR(2) models are identified (noise-compensated
  Yule-Walker, :func:`~wavedriver_control.controllers.lqg.fit_ar2`) and the loop switches to
  :class:`~wavedriver_control.controllers.lqg.LQGController`;
* ``nn``: :meth:`~wavedriver_control.controllers.nn.NNController.load` of ``nn_weights`` (PyTorch).

Timing (the telescope's, :mod:`wavedriver_sim.physics.telescope_model`): frame k spans [k Ts, (k+1) Ts);
the command c_k answering it takes effect tau after the frame's end and is held (zero-order hold)
over [(k+1) Ts + tau, (k+2) Ts + tau).  That is :class:`~wavedriver_control.model.loop_sim.LoopTiming`
(Ts, latency=tau), so the frame average of the correction in effect over frame k is
sum_p wbar_p c_{k-p} with wbar = LoopTiming.plant_weights(); for tau < Ts
wbar = (1 - tau/Ts, tau/Ts), and

    POL_k = m_k + (1 - tau/Ts) c_{k-1} + (tau/Ts) c_{k-2},

the frame-averaged open-loop disturbance plus the measurement noise (the telescope's ZOH with a
fractional-subframe delay is exact, so this holds to rounding).

Bumpless switch to the LQG: the adapter always knows the commands it actually issued, so it
feeds the LQG a measurement corrected by wbar . (issued - LQG's own command history); the LQG
then forms the true POL even while its history still holds the integrator's commands.  Before
the switch the Kalman filter is run over the identification window's POL data, so its state
estimate at the switch is the filtered prior of the current frame, not zero.

:meth:`LoopController.telemetry_gains`: for the integrator its per-mode gain and leak; for the
LQG the per-mode Kalman gain on the current disturbance state and no leak; nothing for the NN.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Protocol

import numpy as np

from wavedriver_control.controllers import KINDS, Controller
from wavedriver_control.controllers.integrator import LeakyIntegrator
from wavedriver_control.model.loop_sim import LoopTiming
from wavedriver_sim.errors import InputError, require


class Log(Protocol):
    """What the controller logs to: :class:`logging.Logger` and an rclpy node's logger both fit."""

    def info(self, message: str, /) -> object: ...

    def error(self, message: str, /) -> object: ...


def loop_timing(frame_period_s: float, tau_s: float) -> LoopTiming:
    """The loop's LoopTiming: Ts, latency tau (subframes do not change the plant weights, 1 is exact)."""
    return LoopTiming(frame_period=frame_period_s, subframes=1, latency=tau_s)


class LoopController:
    """One (sub-)loop's controller as the node drives it; see the module docstring.

    ``noise_var``: measurement noise variance per frame (m^2, scalar or per mode) for the LQG; None
    means estimate it from the noisy minus noiseless reconstructions passed to :meth:`observe`
    over the identification window (their per-mode mean square).  ``logger``: anything with
    ``info(str)`` and ``error(str)`` (a :class:`logging.Logger`, or a node's logger); default the
    module's :mod:`logging` logger.
    """

    def __init__(self, kind: str, n_modes: int, timing: LoopTiming, *, gain: float, leak: float,
                 identify_frames: int = 300, noise_var=None, nn_weights: str = "", logger: Log | None = None,
                 name: str = "loop"):
        require(kind in KINDS, f"{name}: controller must be one of {', '.join(KINDS)}, got {kind!r}")
        self.requested = kind
        self.n_modes = n_modes
        self.timing = timing
        self.name = name
        self._log: Log = logger if logger is not None else logging.getLogger(__name__)
        self._wbar = timing.plant_weights()
        self._issued = np.zeros((len(self._wbar), n_modes))  # c_{k-1}, c_{k-2}, ... actually issued
        self.identify_frames = int(identify_frames)
        self._noise_var = noise_var
        self._pol: list[np.ndarray] = []
        self._noise_sq: list[np.ndarray] = []
        if kind == "nn":
            self.active: Controller = load_nn(nn_weights, n_modes, name, timing)
            self._info(f"{name}: NN controller from {nn_weights}: {describe_nn(self.active)}")
        else:
            self.active = LeakyIntegrator(n_modes, gain=gain, leak=leak)

    @property
    def kind(self) -> str:
        """Kind of the controller now in the loop ('integrator' during the LQG's identification)."""
        return self.active.kind

    def _info(self, text: str) -> None:
        self._log.info(text)

    def observe(self, measured: np.ndarray, noiseless: np.ndarray | None = None) -> np.ndarray:
        """Command (n_modes,) m to hold, from this frame's measurement (n_modes,) m."""
        m = np.asarray(measured, dtype=float)
        if self.requested == "lqg" and self.active.kind == "integrator":
            self._pol.append(m + self._wbar @ self._issued)
            if noiseless is not None and len(noiseless) == m.size:
                self._noise_sq.append((m - np.asarray(noiseless, dtype=float)) ** 2)
            if len(self._pol) > self.identify_frames:  # this frame is the first one the LQG answers
                self._switch_to_lqg()
        if self.active.kind == "lqg":
            m = m + self._wbar @ (self._issued - self.active.state["command_history"])
        command = self.active.observe(m)
        self._issued[1:] = self._issued[:-1]
        self._issued[0] = command
        return command

    def hold(self, command: np.ndarray) -> None:
        """The command actually applied instead of the last one returned (a stroke clip): the integrator's state
        and the issued history take it (anti-windup); the LQG's bumpless correction sees it through the history."""
        command = np.asarray(command, dtype=float)
        self._issued[0] = command
        if isinstance(self.active, LeakyIntegrator):
            self.active.set_state(command)

    def _switch_to_lqg(self) -> None:
        from wavedriver_control.controllers.lqg import LQGController

        window = np.array(self._pol[:self.identify_frames])
        if self._noise_var is not None:
            noise_var, source = self._noise_var, "known"
        elif len(self._noise_sq) >= self.identify_frames:
            noise_var = np.mean(self._noise_sq[:self.identify_frames], axis=0)
            source = "noisy - noiseless over the window"
        else:
            self._pol = []
            self.requested = "integrator"
            self._error(f"{self.name}: no noiseless reconstructions to estimate the measurement noise; "
                        "LQG switch abandoned, staying on the integrator")
            return
        try:
            lqg = LQGController.from_pseudo_open_loop(window, noise_var, self.timing)
        except InputError as exc:
            self._pol = []
            self.requested = "integrator"
            self._error(f"{self.name}: AR(2) identification failed ({exc}); staying on the integrator")
            return
        for y in window:  # warm start: filter the window's POL data (commands corrected to the POL)
            lqg.observe(y - self._wbar @ lqg.state["command_history"])
        self._info(f"{self.name}: switched to LQG-AR(2) after {len(window)} frames; {describe_lqg(lqg, source)}")
        self.active = lqg
        self._pol, self._noise_sq = [], []

    def _error(self, text: str) -> None:
        self._log.error(text)

    def set_integrator(self, gain: float | None = None, leak: float | None = None) -> None:
        """New integrator gain and/or leak (every mode), used from the next :meth:`observe`.

        InputError while another controller (LQG, NN) is in the loop: gain and leak are the integrator's.
        """
        active = self.active
        if not isinstance(active, LeakyIntegrator):
            raise InputError(f"{self.name}: gain and leak belong to the integrator; "
                             f"the loop now runs the {active.kind}")
        if gain is not None:
            active.gain[:] = gain
        if leak is not None:
            active.leak[:] = leak

    def telemetry_gains(self) -> tuple[list[float], list[float]]:
        """(gain, leak) lists for LoopTelemetry: the integrator's; the LQG's Kalman gain on the current
        disturbance state (weight of the newest POL innovation) and no leak; nothing for the NN."""
        state = self.active.state
        if self.active.kind == "integrator":
            return state["gain"].tolist(), state["leak"].tolist()
        if self.active.kind == "lqg":
            return state["kalman_gain"][:, 0].tolist(), []
        return [], []


def _spread(values: np.ndarray, scale: float = 1.0, fmt: str = ".3g") -> str:
    v = np.asarray(values) * scale
    return f"median {np.median(v):{fmt}} [{v.min():{fmt}}, {v.max():{fmt}}]"


def describe_lqg(lqg, noise_source: str) -> str:
    """One-line summary of the identified models: AR(2) coefficients, pole radius and frequency, rms."""
    model, ts = lqg.model, lqg.timing.frame_period
    roots = np.array([np.roots([1.0, -a, -b]) for a, b in zip(model.a1, model.a2)])
    radius = np.abs(roots).max(axis=1)
    freq = np.abs(np.angle(roots)).max(axis=1) / (2 * np.pi * ts)
    return (f"a1 {_spread(model.a1)}, a2 {_spread(model.a2)}, pole radius {_spread(radius)}, "
            f"pole frequency {_spread(freq)} Hz, excitation {_spread(np.sqrt(model.excitation_var), 1e12)} pm rms, "
            f"noise ({noise_source}) {_spread(np.sqrt(lqg.noise_var), 1e12)} pm rms, "
            f"Kalman gain {_spread(lqg.state['kalman_gain'][:, 0])}")


def load_nn(path: str, n_modes: int, name: str = "loop", timing: LoopTiming | None = None):
    """NNController from a file of NNController.save; InputError if torch or the file is missing or wrong.

    A network learns one loop timing (its history is in frames, its plant has the latency): when
    the file records the frame period and latency it was trained for, a loop with other ``timing``
    is refused.
    The library's network is one MLP shared by every mode (input: one mode's measurement and
    command history, output: that mode's command), so the file holds no mode count: the same
    network is applied to each of the loop's ``n_modes`` modes.
    """
    require(path != "", f"{name}: controller nn needs nn_weights (a file written by NNController.save)")
    require(Path(path).is_file(), f"{name}: nn_weights file not found: {path}")
    try:
        import torch

        from wavedriver_control.controllers.nn import NNController, input_size
    except ModuleNotFoundError as exc:
        raise InputError(f"{name}: controller nn needs PyTorch (optional extra, 'make' with NN=1): {exc}") from exc
    try:
        blob = torch.load(path, weights_only=True)
        n_history, hidden, state = int(blob["n_history"]), list(blob["hidden"]), blob["state_dict"]
    except Exception as exc:  # not a torch file, or not the NNController.save layout
        raise InputError(f"{name}: {path} is not an NNController weights file ({type(exc).__name__}: {exc})") from exc
    first, last = state.get("0.weight"), state.get(f"{2 * len(hidden)}.weight")
    require(first is not None and last is not None, f"{name}: {path}: state_dict is not the library's MLP layout")
    require(first.shape[1] == input_size(n_history),
            f"{name}: {path}: the network's input has {first.shape[1]} values, but its history length "
            f"n_history={n_history} needs {input_size(n_history)} (2 n_history + 1)")
    require(last.shape[0] == 1, f"{name}: {path}: the network outputs {last.shape[0]} values; the library's "
            "per-mode network outputs 1 command (one mode)")
    try:
        ctrl = NNController.load(path, n_modes)
    except Exception as exc:
        raise InputError(f"{name}: {path}: weights do not fit the saved architecture: {exc}") from exc
    trained = ctrl.trained_for
    if timing is not None and trained is not None:
        require(np.isclose(trained.frame_period, timing.frame_period, rtol=1e-9, atol=0)
                and np.isclose(trained.latency, timing.latency, rtol=1e-9, atol=1e-12),
                f"{name}: {path} was trained for a {1 / trained.frame_period:g} Hz loop with tau "
                f"{trained.latency * 1e3:g} ms; this loop runs at {1 / timing.frame_period:g} Hz with tau "
                f"{timing.latency * 1e3:g} ms (retrain it: ./wavedriver controllers)")
    return ctrl


def describe_nn(ctrl) -> str:
    """One-line summary of an NNController: layers, history, scale and the timing it was trained for."""
    trained = ("" if ctrl.trained_for is None else
               f", trained at {1 / ctrl.trained_for.frame_period:g} Hz, tau {ctrl.trained_for.latency * 1e3:g} ms")
    return (f"one MLP {list(ctrl.hidden)} shared by the {ctrl.n_modes} modes, history {ctrl.n_history} frames, "
            f"scale {ctrl.scale * 1e12:.3g} pm{trained}")
