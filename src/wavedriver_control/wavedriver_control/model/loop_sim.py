"""Time-domain closed-loop simulator of a modal AO loop (one or many modes at once).

Timing model (frame period Ts, ``subframes`` steps per frame, latency tau):

* the disturbance is given at the subframe rate, dt = Ts / subframes, and is held
  constant over each subframe (it is the subframe average of the true wavefront);
* the WFS integrates the residual over frame k = [k Ts, (k+1) Ts): the measurement
  m_k is the mean of the subframe residuals plus white measurement noise;
* the controller returns c_k, which the DM/M1 holds (zero-order hold) over
  [(k+1) Ts + tau, (k+2) Ts + tau);
* the residual is disturbance minus the held command.

A latency that is not a multiple of dt is handled *exactly*: each residual sample is
the average of the true residual over its subframe, so a subframe in which the
command switches gets the time-weighted mean of the old and new commands.  All the
switch times are computed in integer nanoseconds, so there is no floating-point
drift over long series.  The residual samples are thus subframe averages, and the
WFS measurement (their frame mean) is the exact frame average of the residual.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wavedriver_sim.errors import InputError, require
from wavedriver_sim.physics.conventions import BAND_MIN_HZ

NS = 1_000_000_000  # nanoseconds per second


@dataclass(frozen=True)
class LoopTiming:
    """Frame period (s), subframes per frame and total loop latency (s)."""

    frame_period: float = 0.1
    subframes: int = 10
    latency: float = 1.5e-3

    def __post_init__(self):
        require(1e-6 <= self.frame_period <= 1e3, f"frame_period must be in [1e-6, 1e3] s, got {self.frame_period}")
        require(
            int(self.subframes) == self.subframes and 1 <= self.subframes <= 10_000,
            f"subframes must be an integer in [1, 10000], got {self.subframes}",
        )
        require(
            0.0 <= self.latency <= 10 * self.frame_period,
            f"latency must be in [0, 10 frame periods = {10 * self.frame_period} s], got {self.latency}",
        )
        require(
            self._period_ns % int(self.subframes) == 0,
            f"frame_period {self.frame_period} s must be a whole number of ns per subframe "
            f"(subframes={self.subframes})",
        )

    @property
    def _period_ns(self) -> int:
        return int(round(self.frame_period * NS))

    @property
    def dt(self) -> float:
        """Subframe step (s)."""
        return self.frame_period / self.subframes

    @property
    def nyquist(self) -> float:
        """Loop Nyquist frequency 1 / (2 Ts) (Hz)."""
        return 0.5 / self.frame_period

    def subframe_weights(self) -> np.ndarray:
        """W (subframes, n_lag): subframe i of frame k holds sum_p W[i, p-1] c_{k-p} (exact overlaps)."""
        period = self._period_ns
        step = period // int(self.subframes)
        tau = int(round(self.latency * NS))
        n_lag = 2 + tau // period
        w = np.zeros((int(self.subframes), n_lag))
        for i in range(int(self.subframes)):
            a, b = i * step, (i + 1) * step
            for p in range(1, n_lag + 1):  # c_{k-p} is held over [(1-p) Ts + tau, (2-p) Ts + tau)
                lo, hi = (1 - p) * period + tau, (2 - p) * period + tau
                w[i, p - 1] = max(0, min(b, hi) - max(a, lo)) / step
        return w

    def plant_weights(self) -> np.ndarray:
        """wbar (n_lag,): the WFS sees sum_p wbar[p-1] c_{k-p} of the held commands in frame k."""
        return self.subframe_weights().mean(axis=0)

    def hold_split(self) -> tuple[int, float]:
        """(j, frac): c_k is held over frames k+1+j (fraction 1-frac) and k+2+j (fraction frac)."""
        tau = int(round(self.latency * NS))
        j, rem = divmod(tau, self._period_ns)
        return int(j), rem / self._period_ns


def noise_rms_from_psd(noise_psd: float, frame_period: float) -> float:
    """Per-frame white-noise rms (m) whose one-sided PSD (m^2/Hz) is flat up to 1/(2 Ts)."""
    require(noise_psd >= 0, f"noise_psd must be >= 0 m^2/Hz, got {noise_psd}")
    return float(np.sqrt(noise_psd / (2.0 * frame_period)))


def zoh_average(disturbance: np.ndarray, timing: LoopTiming) -> np.ndarray:
    """Mean of the disturbance over the hold interval of each command c_k, (n_valid, n_modes) m.

    This is the "perfect prediction" command: c_k equal to the true wavefront averaged
    over [(k+1) Ts + tau, (k+2) Ts + tau).  Only frames whose hold interval lies inside
    the series are returned (the first n_valid frames).
    """
    d = np.asarray(disturbance, dtype=float)
    require(d.ndim == 2, f"disturbance must be (n_samples, n_modes), got shape {d.shape}")
    step = timing._period_ns // int(timing.subframes)
    tau = int(round(timing.latency * NS))
    n_sub = int(timing.subframes)
    cum = np.vstack([np.zeros((1, d.shape[1])), np.cumsum(d, axis=0)])  # integral / dt at subframe edges
    n_frames = d.shape[0] // n_sub
    starts = (np.arange(n_frames) + 1) * timing._period_ns + tau
    ends = starts + timing._period_ns
    valid = ends <= d.shape[0] * step
    starts, ends = starts[valid], ends[valid]

    def integral(t_ns):  # integral of d from 0 to t (in units of dt), linear inside a subframe
        i, rem = np.divmod(t_ns, step)
        frac = (rem / step)[:, None]
        nxt = np.minimum(i + 1, d.shape[0])
        return cum[i] + frac * (cum[nxt] - cum[i])

    return (integral(ends) - integral(starts)) / n_sub


@dataclass
class LoopResult:
    """Time series of one closed-loop run (SI units; all arrays have a trailing mode axis)."""

    residual: np.ndarray  # (n_frames * subframes, n_modes) m, subframe averages of the true residual
    measurements: np.ndarray  # (n_frames, n_modes) m, WFS measurements including noise
    commands: np.ndarray  # (n_frames, n_modes) m, c_k held over [(k+1)Ts + tau, (k+2)Ts + tau)
    timing: LoopTiming
    diverged: bool = False
    settle_frames: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def dt(self) -> float:
        return self.timing.dt

    def pseudo_open_loop(self) -> np.ndarray:
        """Pseudo-open-loop measurements m_k + sum_p wbar_p c_{k-p} (n_frames, n_modes) m."""
        wbar = self.timing.plant_weights()
        pol = self.measurements.copy()
        for p, w in enumerate(wbar, start=1):
            pol[p:] += w * self.commands[:-p]
        return pol

    def settled_residual(self) -> np.ndarray:
        """Residual after the first ``settle_frames`` frames (the start-up transient)."""
        return self.residual[self.settle_frames * int(self.timing.subframes):]

    def psd(self, mean_over_modes: bool = True):
        """(f, psd) one-sided residual PSD (Hz, m^2/Hz) of the settled residual at the subframe rate."""
        from wavedriver_sim.physics.psd import one_sided_psd

        f, p = one_sided_psd(self.settled_residual(), self.dt, axis=0)
        return (f, p.mean(axis=1)) if mean_over_modes else (f, p)

    def band_rms(self, f_min: float = BAND_MIN_HZ, f_max: float | None = None) -> np.ndarray:
        """Per-mode residual rms (m) integrated over [f_min, f_max] (default: up to the loop Nyquist)."""
        from wavedriver_sim.physics.psd import band_integral

        f, p = self.psd(mean_over_modes=False)
        f_max = self.timing.nyquist if f_max is None else f_max
        return np.sqrt(np.atleast_1d(band_integral(f, p, f_min, f_max)))


def simulate(
    controller,
    disturbance: np.ndarray,
    timing: LoopTiming = LoopTiming(),
    *,
    noise_rms=0.0,
    noise: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
    settle_frames: int = 0,
    divergence_factor: float = 1e3,
) -> LoopResult:
    """Run ``controller`` in closed loop against ``disturbance`` (n_samples, n_modes) m at the subframe rate.

    Measurement noise is white, ``noise_rms`` m per frame (scalar or per mode), drawn from
    ``rng``, or given explicitly as ``noise`` (n_frames, n_modes) m for common random numbers.
    The run stops and is flagged ``diverged`` when the residual exceeds ``divergence_factor``
    times the peak disturbance or noise (an unstable loop); the remaining samples are NaN.
    """
    d = np.asarray(disturbance, dtype=float)
    require(d.ndim == 2, f"disturbance must be (n_samples, n_modes), got shape {d.shape}")
    n_sub = int(timing.subframes)
    n_frames = d.shape[0] // n_sub
    n_modes = d.shape[1]
    require(n_frames >= 1, f"disturbance must hold at least one frame of {n_sub} subframes, got {d.shape[0]} samples")
    if controller.n_modes != n_modes:
        raise InputError(f"controller has {controller.n_modes} modes but the disturbance has {n_modes}")
    require(0 <= settle_frames < n_frames, f"settle_frames must be in [0, {n_frames}), got {settle_frames}")
    if noise is None:
        sigma = np.broadcast_to(np.asarray(noise_rms, dtype=float), (n_modes,))
        require(bool(np.all(sigma >= 0)), f"noise_rms must be >= 0 m, got {noise_rms}")
        if np.any(sigma > 0):
            if rng is None:
                raise InputError("a numpy Generator rng is needed to draw measurement noise")
            noise = rng.standard_normal((n_frames, n_modes)) * sigma
        else:
            noise = np.zeros((n_frames, n_modes))
    noise = np.asarray(noise, dtype=float)
    require(noise.shape == (n_frames, n_modes), f"noise must have shape {(n_frames, n_modes)}, got {noise.shape}")

    frames = d[: n_frames * n_sub].reshape(n_frames, n_sub, n_modes)
    w = timing.subframe_weights()
    history = np.zeros((w.shape[1], n_modes))  # history[p-1] = c_{k-p}
    residual = np.full((n_frames, n_sub, n_modes), np.nan)
    measurements = np.full((n_frames, n_modes), np.nan)
    commands = np.full((n_frames, n_modes), np.nan)
    limit = divergence_factor * max(float(np.max(np.abs(d))), float(np.max(np.abs(noise), initial=0.0)), 1e-30)
    diverged = False
    add, isfinite, absolute = np.add.reduce, np.isfinite, np.abs  # ufunc methods: r.mean(axis=0) is add / n_sub
    for k in range(n_frames):
        r = frames[k] - w @ history
        residual[k] = r
        m = add(r, axis=0) / n_sub + noise[k]
        measurements[k] = m
        c = np.asarray(controller.observe(m), dtype=float)
        if c.shape != (n_modes,):
            raise InputError(f"controller returned a command of shape {c.shape}, expected ({n_modes},)")
        commands[k] = c
        if not isfinite(c).all() or absolute(r).max() > limit:
            diverged = True
            break
        history[1:] = history[:-1]
        history[0] = c
    notes = [f"loop diverged at frame {k} of {n_frames}: unstable controller"] if diverged else []
    return LoopResult(residual.reshape(n_frames * n_sub, n_modes), measurements, commands, timing,
                      diverged=diverged, settle_frames=settle_frames, notes=notes)
