"""The telescope's wavefront in simulated time: disturbances, correctors and residuals.

Pure numpy (no rclpy): the telescope node is a thin adapter over :class:`TelescopeModel`.

Wavefront vector layout (m rms, rms-normalised modes): ``[segment modes (n_seg) | Zernike
tip, tilt, focus (Noll 2, 3, 4)]``.  The M1 segment actuators correct the segment modes; the
high-bandwidth DM (HBDM) corrects every mode.  Physics runs at the subframe rate
``base_rate_hz * subframes``; a base frame is the fastest sensor's exposure (the LGS WFS when
WaveDriver flies, else the M1 metrology frame).

Time is held as integer subframe counts and the latency as a fraction of a subframe, so a
10-minute run has no float drift.  A command answering the frame that ended at t is applied
at t + tau and then held (zero-order hold).  Every output is a mean over a frame, and the
wavefront is linear in the disturbance and the commands, so a frame's mean is the subframe
disturbance's mean minus each corrector's exact time-mean over the frame (its old and new
commands weighted by when the switch lands: a ZOH with fractional delay).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from wavedriver_sim.errors import require
from wavedriver_sim.physics.conventions import N_TTF
from wavedriver_sim.physics.disturbances import frame_average, generate_modal_series

MODES_PER_BATCH = 16  # modes synthesised together (bounds the start-up memory)
FRAMES_PER_MEAN_BLOCK = 1000  # base frames whose disturbance means step() computes together (one numpy call)
CORRECTORS = ("m1", "hbdm")  # what a command topic can drive (the manifest's ``applies``)
DRIFT_STREAM = 7  # the drift signs' random stream: default_rng((seed, DRIFT_STREAM)), apart from the disturbance's


def run_frames(duration_s: float, base_rate_hz: float, m1_ratio: int) -> int:
    """Base frames in a run: whole M1 frames' worth of ``duration_s``."""
    return int(round(duration_s * base_rate_hz)) // m1_ratio * m1_ratio


def basis_names(pupil: str) -> tuple[str, str]:
    """(full wavefront basis, segment-only basis) ids used on the topics."""
    return f"{pupil}_ptt+noll2-4", f"{pupil}_ptt"


@dataclass(frozen=True)
class TelescopeConfig:
    """What the telescope simulates.  Rates in Hz, times in s, WFEs in m rms per mode."""

    n_segment_modes: int
    base_rate_hz: float
    subframes: int
    m1_ratio: int            # base frames per M1 metrology frame
    hbdm: bool               # is the high-bandwidth DM (WaveDriver) in the loop?
    tau_s: float             # latency from the end of a frame to its command taking effect
    duration_s: float
    seed: int
    segment_wfe_m: float
    ttf_wfe_m: float
    f0_hz: float
    alpha: float
    psd_form: str = "gui"
    band_max_hz: float = 5.0  # the input WFE is normalised over [1/600 s, band_max_hz]
    ngs_ratio: int = 0        # base frames per NGS (photonic-lantern) frame; 0: no NGS sensor
    segment_drift_m_per_s: float = 0.0  # linear drift of every segment mode, m/s (sign per mode: seeded)
    hbdm_stroke_m: float = 0.0  # HBDM range per segment mode, m (its commands are clipped to +-range); 0: none

    @property
    def n_modes(self) -> int:
        return self.n_segment_modes + N_TTF

    @property
    def subframe_dt(self) -> float:
        return 1.0 / (self.base_rate_hz * self.subframes)

    @property
    def n_frames(self) -> int:
        return run_frames(self.duration_s, self.base_rate_hz, self.m1_ratio)


@dataclass
class FrameOutput:
    """What one base frame produced (coefficients frame-averaged, m rms)."""

    frame: int
    t_end_ns: int
    disturbance: np.ndarray
    residual: np.ndarray
    m1_frame: int | None       # index of the M1 frame that ended with this base frame, if any
    m1_error: np.ndarray | None
    ngs_frame: int | None = None      # index of the NGS frame that ended with this base frame, if any
    ngs_residual: np.ndarray | None = None  # its tip/tilt/focus residual, averaged over the NGS frame


class _HeldCommand:
    """A zero-order-held corrector command with pending updates (t_apply in subframe units)."""

    def __init__(self, n: int):
        self.value = np.zeros(n)
        self.pending: list[tuple[float, np.ndarray]] = []

    def schedule(self, t_apply: float, command: np.ndarray) -> None:
        self.pending.append((t_apply, np.asarray(command, dtype=float)))
        self.pending.sort(key=lambda p: p[0])

    def mean(self, t0: float, t1: float) -> np.ndarray:
        """Time-mean of the held command over [t0, t1) (subframe units), applying updates due by t1."""
        total = np.zeros_like(self.value)
        t = float(t0)
        while self.pending and self.pending[0][0] < t1:
            t_apply, cmd = self.pending.pop(0)
            t_apply = max(t_apply, t)
            total += (t_apply - t) * self.value
            t, self.value = t_apply, cmd
        total += (t1 - t) * self.value
        return total / (t1 - t0)


class TelescopeModel:
    """Advance the wavefront a base frame at a time and take corrector commands.

    ``step()`` returns the frame just simulated; ``apply_m1`` / ``apply_hbdm`` schedule the
    command answering a given frame (it takes effect ``tau_s`` after that frame's end).  With
    ``segment_drift_m_per_s`` every segment mode also drifts linearly (a slow thermal drift of the
    segments), and with ``hbdm_stroke_m`` the HBDM's segment modes stop at +-stroke.
    """

    def __init__(self, config: TelescopeConfig):
        c = config
        require(c.n_segment_modes >= 1, f"n_segment_modes must be >= 1, got {c.n_segment_modes}")
        require(c.subframes >= 1, f"subframes must be >= 1, got {c.subframes}")
        require(c.m1_ratio >= 1, f"m1_ratio must be >= 1, got {c.m1_ratio}")
        require(c.ngs_ratio >= 0, f"ngs_ratio must be >= 0, got {c.ngs_ratio}")
        require(c.tau_s >= 0, f"tau_s must be >= 0 s, got {c.tau_s}")
        require(c.hbdm_stroke_m >= 0, f"hbdm_stroke_m must be >= 0 m (0: unlimited), got {c.hbdm_stroke_m}")
        require(c.n_frames >= 1, f"duration_s={c.duration_s} is shorter than one M1 frame")
        self.config = c
        self.n_sub = c.subframes
        self.tau_sub = c.tau_s / c.subframe_dt  # latency in subframes (may be fractional)
        n_samples = c.n_frames * c.subframes
        rng = np.random.default_rng(c.seed)
        wfe = np.r_[np.full(c.n_segment_modes, c.segment_wfe_m), np.full(N_TTF, c.ttf_wfe_m)]
        band_max = min(c.band_max_hz, 0.5 / c.subframe_dt)
        # Synthesised a batch of modes at a time: the double-precision spectrum and series of all
        # modes at once would take ~20x the float32 result (12 GB for 10 min at 1 kHz, 10 subframes).
        self.disturbance = np.empty((n_samples, c.n_modes), dtype=np.float32)
        drift = self.drift_rates()
        t_mid = (np.arange(n_samples) + 0.5) * c.subframe_dt  # a subframe's mean of a ramp: its mid-time value
        for lo in range(0, c.n_modes, MODES_PER_BATCH):
            hi = min(lo + MODES_PER_BATCH, c.n_modes)
            batch = generate_modal_series(
                hi - lo, n_samples, c.subframe_dt, wfe[lo:hi], c.f0_hz, c.alpha, form=c.psd_form,
                f_max=band_max, rng=rng)
            if np.any(drift[lo:hi]):
                batch += t_mid[:, None] * drift[None, lo:hi]
            self.disturbance[:, lo:hi] = batch
        self.m1 = _HeldCommand(c.n_segment_modes)
        self.hbdm = _HeldCommand(c.n_modes)
        self.frame = 0
        self._means_from, self._means = 0, np.empty((0, c.n_modes))  # frame means of a block of frames
        self._m1_acc = np.zeros(c.n_segment_modes)
        self._ngs_acc = np.zeros(N_TTF)

    @property
    def n_frames(self) -> int:
        return self.config.n_frames

    def drift_rates(self) -> np.ndarray:
        """Drift rate of every mode (n_modes,) m/s: +-segment_drift_m_per_s on the segment modes (sign drawn from
        the run's seed, its own stream), 0 on tip/tilt/focus."""
        c = self.config
        out = np.zeros(c.n_modes)
        if c.segment_drift_m_per_s:
            signs = np.random.default_rng((c.seed, DRIFT_STREAM)).choice((-1.0, 1.0), c.n_segment_modes)
            out[:c.n_segment_modes] = c.segment_drift_m_per_s * signs
        return out

    @property
    def done(self) -> bool:
        return self.frame >= self.n_frames

    def frame_end_ns(self, frame: int) -> int:
        """Simulated time at the end of base frame ``frame``, ns."""
        return round((frame + 1) * 1e9 / self.config.base_rate_hz)

    def step(self) -> FrameOutput:
        """Simulate the next base frame subframe by subframe."""
        require(not self.done, "the run is over: no frames left")
        c, k, n = self.config, self.frame, self.n_sub
        # Everything below is linear in the subframe values, so frame means are enough: the
        # residual's mean is the disturbance's minus the correctors' (exact for the ZOH).
        dist = self._frame_mean(k)
        m1 = self.m1.mean(k * n, (k + 1) * n)
        residual = dist - (self.hbdm.mean(k * n, (k + 1) * n) if c.hbdm else 0.0)
        residual[:c.n_segment_modes] -= m1
        self._m1_acc += dist[:c.n_segment_modes] - m1
        out = FrameOutput(k, self.frame_end_ns(k), dist, residual, None, None)
        if (k + 1) % c.m1_ratio == 0:
            out.m1_frame = (k + 1) // c.m1_ratio - 1
            out.m1_error = self._m1_acc / c.m1_ratio
            self._m1_acc = np.zeros(c.n_segment_modes)
        if c.ngs_ratio:
            self._ngs_acc += out.residual[c.n_segment_modes:]
            if (k + 1) % c.ngs_ratio == 0:
                out.ngs_frame = (k + 1) // c.ngs_ratio - 1
                out.ngs_residual = self._ngs_acc / c.ngs_ratio
                self._ngs_acc = np.zeros(N_TTF)
        self.frame += 1
        return out

    def _frame_mean(self, k: int) -> np.ndarray:
        """The disturbance's mean over base frame ``k`` (n_modes,), double precision: from a block of frames
        whose means one numpy call gives (the same sums, subframe by subframe, as a frame's own mean)."""
        if not self._means_from <= k < self._means_from + len(self._means):
            n, last = self.n_sub, min(k + FRAMES_PER_MEAN_BLOCK, self.n_frames)
            self._means_from, self._means = k, frame_average(self.disturbance[k * n:last * n], n)
        return self._means[k - self._means_from].copy()

    def _apply_at(self, frame_end_sub: int) -> float:
        return frame_end_sub + self.tau_sub

    def corrector(self, name: str) -> Callable[[int, np.ndarray], None]:
        """The apply function of corrector ``name`` (one of CORRECTORS): ``apply(frame, command)``."""
        require(name in CORRECTORS, f"unknown corrector {name!r}; the telescope has {', '.join(CORRECTORS)}")
        return {"m1": self.apply_m1, "hbdm": self.apply_hbdm}[name]

    def apply_m1(self, m1_frame: int, command: np.ndarray) -> None:
        """Schedule the M1 segment command answering M1 frame ``m1_frame`` (m rms per segment mode)."""
        command = np.asarray(command, dtype=float)
        require(command.shape == (self.config.n_segment_modes,),
                "M1 command has {} modes, expected {}", command.size, self.config.n_segment_modes)
        end_sub = (m1_frame + 1) * self.config.m1_ratio * self.n_sub
        self.m1.schedule(self._apply_at(end_sub), command)

    def apply_hbdm(self, frame: int, command: np.ndarray) -> None:
        """Schedule the HBDM command answering base frame ``frame`` (m rms, full wavefront vector)."""
        command = np.asarray(command, dtype=float)
        require(command.shape == (self.config.n_modes,),
                "HBDM command has {} modes, expected {}", command.size, self.config.n_modes)
        if self.config.hbdm_stroke_m > 0:  # the mirror cannot go further: its segment modes stop at the range
            stroke = self.config.hbdm_stroke_m
            command = np.r_[np.clip(command[:self.config.n_segment_modes], -stroke, stroke),
                            command[self.config.n_segment_modes:]]
        self.hbdm.schedule(self._apply_at((frame + 1) * self.n_sub), command)
