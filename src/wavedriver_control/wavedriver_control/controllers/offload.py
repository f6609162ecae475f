"""The M1 and HBDM loops as one two-stage corrector on the segment modes (no ROS): what the nodes and the
time-domain simulation (:mod:`wavedriver_control.studies.two_stage_sim`) run.

:class:`M1Stage` is the M1 loop's control law by ``mode``:

* ``metrology``: integrate the M1 laser metrology (the M1 error: disturbance minus M1, averaged over the
  M1 frame; it does not see the HBDM);
* ``offload``: integrate the HBDM's average position over the M1 frame (woofer-tweeter offload: M1 takes
  over what the HBDM holds);
* ``off``: command zero.

:class:`HbdmSegmentStage` is the HBDM's segment-mode law: its controller (a
:class:`~wavedriver_control.controllers.loop.LoopController` on the LGS WFS) and, by ``compensation``,

* ``none``: the controller's output is the HBDM command;
* ``split``: the controller's output is the total correction u; the HBDM applies u minus the M1 command in
  effect from the same instant (at an M1 frame end, the M1 command answering that frame: both land tau after
  it).  The telescope's ZOH then gives HBDM + M1 = the controller's u exactly, so the M1 only moves the
  correction between the mirrors (see :mod:`wavedriver_control.model.two_stage`).

and ``stroke_m`` (> 0): the HBDM's range per mode; a command beyond it is clipped and the controller is told the
command actually applied (anti-windup).  The stage also forms the offload signal: the mean HBDM position over
each M1 frame from the commands as issued (the telescope's ZOH with latency, ``LoopTiming.plant_weights``),
complete one base frame before the M1 frame ends.
"""
from __future__ import annotations

import numpy as np

from wavedriver_control.controllers.loop import LoopController
from wavedriver_sim.errors import require

M1_MODES = ("metrology", "offload", "off")
COMPENSATIONS = ("none", "split")


class PositionAverage:
    """Mean HBDM position over each M1 frame of ``ratio`` base frames, from the commands as they are issued.

    Base frame k holds sum_p wbar[p-1] c_{k-p}; once c_k is issued the position of frame k+1 is known, so the
    mean over an M1 frame is complete after the command of its second-to-last base frame (with one base frame
    per M1 frame, the first M1 frame, before any command, comes with the first).
    """

    def __init__(self, n_modes: int, ratio: int, wbar: np.ndarray):
        require(ratio >= 1, f"ratio must be >= 1 base frame per M1 frame, got {ratio}")
        self.ratio, self.wbar = ratio, np.asarray(wbar, dtype=float)
        self._history = np.zeros((len(self.wbar), n_modes))  # c_k, c_{k-1}, ...
        self._sum = np.zeros(n_modes)  # base frame 0 holds nothing
        self._next = 1  # the base frame whose position the next command completes

    def add(self, frame: int, command: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """Account the command c_frame; the (M1 frame, mean position) pairs this completes (in frame order)."""
        require(frame + 1 == self._next, f"HBDM commands must come in frame order: got {frame}, "
                f"expected {self._next - 1}")
        done = []
        if frame == 0 and self.ratio == 1:
            done.append((0, self._sum.copy()))
            self._sum = np.zeros_like(self._sum)
        self._history[1:] = self._history[:-1]
        self._history[0] = command
        self._sum += self.wbar @ self._history
        k = self._next
        self._next += 1
        if (k + 1) % self.ratio == 0:
            done.append(((k + 1) // self.ratio - 1, self._sum / self.ratio))
            self._sum = np.zeros_like(self._sum)
        return done


class HbdmSegmentStage:
    """The HBDM's segment-mode command each base frame; see the module docstring."""

    def __init__(self, controller: LoopController, ratio: int, *, compensation: str = "none",
                 stroke_m: float = 0.0):
        require(compensation in COMPENSATIONS,
                f"compensation must be one of {', '.join(COMPENSATIONS)}, got {compensation!r}")
        require(stroke_m >= 0, f"stroke must be >= 0 m (0: unlimited), got {stroke_m}")
        self.controller, self.ratio = controller, ratio
        self.compensation, self.stroke_m = compensation, stroke_m
        n = controller.n_modes
        self.m1 = np.zeros(n)  # the M1 command in effect (split)
        self.average = PositionAverage(n, ratio, controller.timing.plant_weights())

    def needs_m1(self, frame: int) -> int | None:
        """The M1 frame whose command this base frame's HBDM command needs (split, at an M1 frame end), else None."""
        if self.compensation == "split" and (frame + 1) % self.ratio == 0:
            return (frame + 1) // self.ratio - 1
        return None

    def step(self, frame: int, measured: np.ndarray, noiseless: np.ndarray | None = None,
             m1_command: np.ndarray | None = None) -> tuple[np.ndarray, list[tuple[int, np.ndarray]]]:
        """(HBDM segment command, the (M1 frame, mean HBDM position) pairs it completes) for base frame ``frame``.

        ``m1_command``: with split, the M1 command answering the M1 frame that ends with this base frame.
        """
        u = self.controller.observe(measured, noiseless)
        if self.needs_m1(frame) is not None:
            require(m1_command is not None, f"split compensation: base frame {frame} needs the M1 command")
            self.m1 = np.asarray(m1_command, dtype=float)
        command = u - self.m1 if self.compensation == "split" else u
        if self.stroke_m > 0:
            clipped = np.clip(command, -self.stroke_m, self.stroke_m)
            if np.any(clipped != command):
                self.controller.hold(clipped + self.m1 if self.compensation == "split" else clipped)
            command = clipped
        return command, self.average.add(frame, command)


class M1Stage:
    """The M1 loop's command each M1 frame from its metrology and/or the HBDM's offload, by ``mode``."""

    def __init__(self, mode: str, controller: LoopController):
        require(mode in M1_MODES, f"mode must be one of {', '.join(M1_MODES)}, got {mode!r}")
        self.mode, self.controller = mode, controller

    def step(self, metrology: np.ndarray, offload: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(command, the controller's input) for one M1 frame; ``offload`` is needed in offload mode."""
        if self.mode == "off":
            return np.zeros(self.controller.n_modes), np.zeros(self.controller.n_modes)
        if self.mode == "offload":
            require(offload is not None, "offload mode: the HBDM's mean position over the M1 frame is needed")
            x = np.asarray(offload, dtype=float)
        else:
            x = np.asarray(metrology, dtype=float)
        return self.controller.observe(x), x
