"""Two-rate model of the M1 loop and the HBDM loop on the same segment modes: residual PSD, WFE, stroke.

ROS-free, numpy (python-control is not needed: the margins are read off exact frequency responses).
One segment mode; the telescope's timing (:mod:`wavedriver_sim.physics.telescope_model`): base frames of
Tb = 1/hbdm_rate, M1 frames of N = hbdm_rate / m1_rate base frames, latency tau < Tb.  Everything is
a frame mean, so the model is exact on the frame-averaged disturbance sequence dbar_k (its PSD is the
continuous input PSD times sinc^2(f Tb), folded into [0, 1/(2 Tb)]: ``loop_defaults.sampled_input_psd``).

Base frame k (phase i = k mod N inside M1 frame j), r = tau / Tb:

    HBDM position   p_h,k = (1 - r) c_{k-1} + r c_{k-2}
    M1 position     p_m,k = (1 - r) m_j + r m_{j-1} at i = 0 (the M1 command lands tau into the
                    frame), m_j otherwise (m_j: the newest M1 command, answering M1 frame j-1)
    residual        e_k = dbar_k - p_h,k - p_m,k              (what the LGS WFS sees)
    HBDM            c_k = l_h c_{k-1} + g_h (e_k + n_k)       (leaky integrator, WFS noise n_k)
    M1 error        dbar_k - p_m,k                            (what the metrology sees: M1 alone)

and at the last base frame of an M1 frame (i = N - 1) the M1 loop issues m_new = l_m m + g_m x_j with

    metrology   x_j = mean over the M1 frame of the M1 error + metrology noise   (today's graph)
    offload     x_j = mean over the M1 frame of p_h: the HBDM's own average position (woofer-tweeter:
                M1 takes over what the HBDM holds; known one base frame before the M1 frame ends)
    off         no M1 command (m = 0)

With ``compensation='split'`` the HBDM's integrator is the total correction, u_k = l_h u_{k-1} + g_h (e_k +
n_k), and the HBDM applies c_k = u_k - m (m: the M1 command in effect from the same instant, tau after the
frame: the M1 command issued at this frame at an M1 frame end).  Then p_h + p_m = (1 - r) u_{k-1} + r u_{k-2}
exactly: the residual is the HBDM-alone loop's for any M1 gain, and the M1 only moves the correction from
the HBDM to M1 (its stroke).  Without it (``none``) c_k = u_k and the M1's steps reach the residual.

The pair is a linear periodically time-varying system (period N base frames).  Lifted over one M1
frame it is time-invariant: x_{j+1} = A x_j + B w_j, y_j = C x_j + D w_j (w_j: the N base frames'
inputs).  For an input exp(2 pi i nu k Tb) the steady-state output at phase i is Y_i(nu) exp(2 pi i nu
j N Tb); written as harmonics, output frequency nu + q / (N Tb) carries
Q_q(nu) = (1/N) sum_i Y_i(nu) exp(-2 pi i (nu Tb + q/N) i).  A stationary input of one-sided PSD
S(nu) then gives the (time-averaged) one-sided output PSD

    S_y(f) = sum_q |Q_q(f - q f1)|^2 S(|f - q f1| folded),     f1 = 1 / (N Tb)

(for the metrology noise, white at the M1 rate, only q = 0: S_y(f) = |Q_0(f)|^2 2 sigma_1^2 T1).  With
M1 off it reduces to ``loop_defaults.sampled_loop_wfe_pm`` (|1/(1+L)|^2 S_in + |L/(1+L)|^2 S_n), which
the tests check.

Stability: all eigenvalues of the lifted A inside the unit circle; margins (the budget's 2.5 / 45 deg)
of each loop with the other one closed: the HBDM's own loop (single rate: the M1 loop does not see the
HBDM in metrology mode, and in offload mode it is an outer loop), and the M1 loop broken at its command
with the HBDM loop closed, which is time-invariant at the M1 rate (read off its frequency response on a
dense grid, the Nyquist end included).
"""
from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from wavedriver_control.model.budget import GAIN_MARGIN_MIN, PHASE_MARGIN_MIN_DEG, discrete_stability
from wavedriver_control.model.loop_defaults import DESIGN_INPUTS, LoopDesign, sampled_input_psd
from wavedriver_sim.errors import InputError, require
from wavedriver_sim.physics.conventions import BAND_MIN_HZ

ARCHITECTURES = ("metrology", "offload", "off")
COMPENSATIONS = ("none", "split")
# state: HBDM controller state, c_{k-1}, c_{k-2}, m (newest M1 command), m_prev, metrology sum, HBDM-position sum
N_STATE = 7
U1, C1, C2, M, MPREV, ACC_E, ACC_A = range(N_STATE)
# inputs per base frame: frame-averaged disturbance, HBDM WFS noise, metrology noise (used at i = N-1),
# external M1 command (only when the M1 loop is broken for its margins)
N_INPUT = 4
W_D, W_N, W_N1, W_U = range(N_INPUT)
# outputs per base frame: residual, HBDM command issued, HBDM position, M1 position, offload signal
OUTPUTS = ("residual", "hbdm_command", "hbdm_position", "m1_position", "offload")
N_OUT = len(OUTPUTS)
N_LOG, N_LIN = 1500, 3000  # input frequency grid: log-spaced from f_min, and linear, merged


@dataclass(frozen=True)
class TwoStageDesign:
    """Rates (Hz), latency (s), the input (pm rms per mode over [1/600 s, band_max_hz], f0 Hz, alpha) and noises
    (pm rms per frame: the HBDM's LGS WFS per base frame, the metrology per M1 frame).  Defaults: the default
    scenario (``loop_defaults.DESIGN_INPUTS``)."""

    hbdm_rate_hz: float = DESIGN_INPUTS["hbdm_segments"].rate_hz
    m1_rate_hz: float = DESIGN_INPUTS["m1_metrology"].rate_hz
    tau_s: float = DESIGN_INPUTS["hbdm_segments"].tau_s
    wfe_in_pm: float = DESIGN_INPUTS["hbdm_segments"].wfe_in_pm
    f0_hz: float = DESIGN_INPUTS["hbdm_segments"].f0_hz
    alpha: float = DESIGN_INPUTS["hbdm_segments"].alpha
    band_max_hz: float = DESIGN_INPUTS["hbdm_segments"].band_max_hz
    hbdm_noise_pm: float = DESIGN_INPUTS["hbdm_segments"].noise_pm
    metrology_noise_pm: float = DESIGN_INPUTS["m1_metrology"].noise_pm

    def __post_init__(self) -> None:
        ratio = self.hbdm_rate_hz / self.m1_rate_hz
        require(abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1,
                f"hbdm_rate_hz {self.hbdm_rate_hz:g} must be an integer multiple of m1_rate_hz {self.m1_rate_hz:g}")
        require(0.0 <= self.tau_s < 1.0 / self.hbdm_rate_hz, f"tau_s must be in [0, 1/hbdm_rate_hz), got {self.tau_s}")
        require(self.hbdm_noise_pm >= 0 and self.metrology_noise_pm >= 0, "noises must be >= 0 pm")

    @property
    def ratio(self) -> int:
        return int(round(self.hbdm_rate_hz / self.m1_rate_hz))

    @property
    def tb(self) -> float:
        return 1.0 / self.hbdm_rate_hz

    @property
    def t1(self) -> float:
        return 1.0 / self.m1_rate_hz

    def input_design(self) -> LoopDesign:
        """The HBDM's single-rate design inputs (loop_defaults): its rate, latency, input and noise."""
        return LoopDesign(rate_hz=self.hbdm_rate_hz, tau_s=self.tau_s, wfe_in_pm=self.wfe_in_pm, f0_hz=self.f0_hz,
                          alpha=self.alpha, noise_pm=self.hbdm_noise_pm, band_max_hz=self.band_max_hz)


@dataclass(frozen=True)
class TwoStageGains:
    """Leaky-integrator gains (per frame of each loop's own rate) and leaks."""

    hbdm_gain: float
    hbdm_leak: float
    m1_gain: float = 0.0
    m1_leak: float = 1.0


@dataclass(frozen=True)
class Architecture:
    """``mode``: metrology | offload | off (what the M1 loop integrates); ``compensation``: none (the HBDM's
    integrator drives the HBDM) or split (the HBDM's integrator is the total correction u, and the HBDM applies
    u minus the M1 command in effect at the same time, so the M1 moves the correction between the mirrors
    without changing it)."""

    mode: str
    compensation: str = "none"

    def __post_init__(self) -> None:
        require(self.mode in ARCHITECTURES, f"mode must be one of {', '.join(ARCHITECTURES)}, got {self.mode!r}")
        require(self.compensation in COMPENSATIONS,
                f"compensation must be one of {', '.join(COMPENSATIONS)}, got {self.compensation!r}")

    @property
    def name(self) -> str:
        return self.mode + ("+split" if self.compensation == "split" and self.mode != "off" else "")

    @classmethod
    def parse(cls, text: str) -> "Architecture":
        """'offload+split' -> Architecture('offload', 'split')."""
        mode, _, comp = text.partition("+")
        return cls(mode, comp or "none")


# --------------------------------------------------------------------------- the base-frame recursion
def _step(x: np.ndarray, w: np.ndarray, phase: int, n: int, r: float, g: TwoStageGains, arch: Architecture,
          broken: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """One base frame: (next state, outputs); x (N_STATE, ...), w (N_INPUT, ...), linear in both.

    ``broken``: the M1 command is the external input W_U (the M1 loop opened at its command), for margins.
    """
    u1, c1, c2, m, m_prev, acc_e, acc_a = x
    d, noise, noise1, ext = w
    p_m = (1.0 - r) * m + r * m_prev if phase == 0 else m
    p_h = (1.0 - r) * c1 + r * c2
    e = d - p_h - p_m
    u = g.hbdm_leak * u1 + g.hbdm_gain * (e + noise)
    acc_e = acc_e + (d - p_m)
    acc_a = acc_a + p_h
    offload = acc_a / n
    m_next, new_prev = m, m_prev
    if phase == n - 1:
        if broken:
            m_next = ext
        elif arch.mode == "metrology":
            m_next = g.m1_leak * m + g.m1_gain * (acc_e / n + noise1)
        elif arch.mode == "offload":
            m_next = g.m1_leak * m + g.m1_gain * offload
        else:
            m_next = 0.0 * m
        new_prev = m
        acc_e, acc_a = 0.0 * acc_e, 0.0 * acc_a
    c = u - m_next if arch.compensation == "split" else u
    x_next = np.stack([u, c, c1, m_next, new_prev, acc_e, acc_a])
    y = np.stack([e, c, p_h, p_m, offload])
    return x_next, y


@dataclass
class Lifted:
    """The pair lifted over one M1 frame: x_{j+1} = A x_j + B w_j; output at phase i: C[i] x_j + D[i] w_j.

    w_j stacks the N base frames' inputs, N_INPUT per frame (frame i's at columns N_INPUT i ...).
    """

    a: np.ndarray  # (N_STATE, N_STATE)
    b: np.ndarray  # (N_STATE, N_INPUT N)
    c: np.ndarray  # (N, N_OUT, N_STATE)
    d: np.ndarray  # (N, N_OUT, N_INPUT N)

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.a))))


def lift(design: TwoStageDesign, gains: TwoStageGains, arch: Architecture, broken: bool = False) -> Lifted:
    """The lifted matrices, by propagating the state and inputs (as linear forms) through N base frames."""
    n, r = design.ratio, design.tau_s / design.tb
    cols = N_STATE + N_INPUT * n
    x = np.zeros((N_STATE, cols))
    x[:, :N_STATE] = np.eye(N_STATE)
    c_rows, d_rows = [], []
    for i in range(n):
        w = np.zeros((N_INPUT, cols))
        w[:, N_STATE + N_INPUT * i:N_STATE + N_INPUT * (i + 1)] = np.eye(N_INPUT)
        x, y = _step(x, w, i, n, r, gains, arch, broken)
        c_rows.append(y[:, :N_STATE])
        d_rows.append(y[:, N_STATE:])
    return Lifted(x[:, :N_STATE], x[:, N_STATE:], np.array(c_rows), np.array(d_rows))


def _responses(lifted: Lifted, design: TwoStageDesign, nu: np.ndarray, kind: int) -> np.ndarray:
    """Y (n_f, N, N_OUT): steady-state outputs at each phase for the input ``kind`` = exp(2 pi i nu k Tb).

    For W_D, W_N (base-rate sequences) every frame carries the exponential; for W_N1 and W_U (one value per
    M1 frame, used at its last base frame) the input is exp(2 pi i nu j T1) at that frame.
    """
    n, tb = design.ratio, design.tb
    nu = np.asarray(nu, dtype=float)
    if kind in (W_D, W_N):
        omega = np.exp(2j * np.pi * nu[:, None] * tb * np.arange(n)[None, :])  # (n_f, N): input kind's columns
        b, d = lifted.b[:, kind::N_INPUT], lifted.d[:, :, kind::N_INPUT]
    else:
        omega = np.ones((nu.size, 1), dtype=complex)
        col = N_INPUT * (n - 1) + kind
        b, d = lifted.b[:, col:col + 1], lifted.d[:, :, col:col + 1]
    z1 = np.exp(2j * np.pi * nu * n * tb)
    lhs = z1[:, None, None] * np.eye(N_STATE)[None] - lifted.a[None]
    xi = np.linalg.solve(lhs, (omega @ b.T)[..., None])[..., 0]  # (n_f, N_STATE)
    y = xi @ lifted.c.reshape(-1, N_STATE).T + omega @ d.reshape(n * N_OUT, -1).T
    return y.reshape(nu.size, n, N_OUT)


def _harmonics(y: np.ndarray, nu: np.ndarray, design: TwoStageDesign) -> np.ndarray:
    """Q (n_f, N, N_OUT): Q[:, q] carries output frequency nu + q f1 (see the module docstring)."""
    n, tb = design.ratio, design.tb
    i = np.arange(n)
    phase = np.exp(-2j * np.pi * nu[:, None] * tb * i[None, :])  # (n_f, N)
    dft = np.exp(-2j * np.pi * np.outer(np.arange(n), i) / n) / n  # (q, i)
    return np.einsum("qi,fio->fqo", dft, phase[..., None] * y)


def _fold(f: np.ndarray, nyquist: float) -> np.ndarray:
    """|f| folded into [0, nyquist] (periodic with 2 nyquist)."""
    p = np.mod(f, 2 * nyquist)
    return np.where(p > nyquist, 2 * nyquist - p, p)


def frequency_grid(design: TwoStageDesign, f_min: float = BAND_MIN_HZ, n_log: int = N_LOG,
                   n_lin: int = N_LIN) -> np.ndarray:
    """Output frequencies (Hz): log-spaced from f_min and linear to the base Nyquist frequency, merged."""
    nyq = 0.5 * design.hbdm_rate_hz
    return np.unique(np.r_[np.logspace(np.log10(f_min), np.log10(nyq), n_log), np.linspace(f_min, nyq, n_lin)])


@dataclass
class TwoStageResult:
    """Model figures of one design, gains and architecture (pm rms per mode, one-sided PSDs in pm^2/Hz)."""

    architecture: str
    gains: TwoStageGains
    residual_pm: float            # residual over [f_min, base Nyquist]: what `analyze` reports
    residual_parts_pm: dict       # the same from the disturbance, the HBDM WFS noise, the metrology noise
    hbdm_stroke_pm: float         # rms of the HBDM command (segment mode), every frequency above f_min
    m1_stroke_pm: float           # rms of the M1 position
    spectral_radius: float
    hbdm_margins: tuple[float, float]  # (gain margin, phase margin deg) of the HBDM loop
    m1_margins: tuple[float, float] | None  # of the M1 loop with the HBDM loop closed (None when off)

    @property
    def stable(self) -> bool:
        ok = self.spectral_radius < 1.0 and _margins_ok(self.hbdm_margins)
        return ok and (self.m1_margins is None or _margins_ok(self.m1_margins))

    def summary(self) -> dict:
        """JSON-ready figures (no arrays)."""
        return {"architecture": self.architecture, "gains": asdict(self.gains), "residual_pm": self.residual_pm,
                "residual_parts_pm": self.residual_parts_pm, "hbdm_stroke_pm": self.hbdm_stroke_pm,
                "m1_stroke_pm": self.m1_stroke_pm, "spectral_radius": self.spectral_radius,
                "hbdm_margins": list(self.hbdm_margins),
                "m1_margins": None if self.m1_margins is None else list(self.m1_margins), "stable": self.stable}


def _margins_ok(margins: tuple[float, float]) -> bool:
    return margins[0] > GAIN_MARGIN_MIN and margins[1] > PHASE_MARGIN_MIN_DEG


def output_psds(design: TwoStageDesign, gains: TwoStageGains, arch: Architecture, f: np.ndarray,
                outputs: tuple[str, ...] = ("residual", "hbdm_command")) -> dict[str, dict[str, np.ndarray]]:
    """One-sided PSDs (pm^2/Hz) at output frequencies f of each output, per source: {output: {source: psd}}."""
    lifted = lift(design, gains, arch)
    n, f1 = design.ratio, design.m1_rate_hz
    nyq = 0.5 * design.hbdm_rate_hz
    idx = [OUTPUTS.index(o) for o in outputs]
    s_noise = 2.0 * design.hbdm_noise_pm**2 * design.tb
    out: dict[str, dict[str, np.ndarray]] = {o: {} for o in outputs}
    for source, kind in (("disturbance", W_D), ("hbdm_noise", W_N)):
        total = np.zeros((f.size, len(idx)))
        for q in range(n):
            nu = f - q * f1
            nu_in = _fold(nu, nyq)
            s_in = sampled_input_psd(design.input_design(), np.maximum(nu_in, 1e-12)) if kind == W_D \
                else np.full(f.size, s_noise)
            qk = _harmonics(_responses(lifted, design, nu, kind), nu, design)[:, q, :][:, idx]
            total += np.abs(qk) ** 2 * s_in[:, None]
        for j, o in enumerate(outputs):
            out[o][source] = total[:, j]
    q0 = _harmonics(_responses(lifted, design, f, W_N1), f, design)[:, 0, :][:, idx]
    s1 = 2.0 * design.metrology_noise_pm**2 * design.t1
    for j, o in enumerate(outputs):
        out[o]["metrology_noise"] = np.abs(q0[:, j]) ** 2 * s1
    return out


def m1_loop_response(design: TwoStageDesign, gains: TwoStageGains, arch: Architecture,
                     nu1: np.ndarray) -> np.ndarray:
    """L(exp(2 pi i nu1 T1)) of the M1 loop broken at its command, the HBDM loop closed (negative feedback)."""
    lifted = lift(design, gains, arch, broken=True)
    y = _responses(lifted, design, nu1, W_U)
    n = design.ratio
    z1 = np.exp(-2j * np.pi * nu1 * design.t1)
    ctrl = gains.m1_gain / (1.0 - gains.m1_leak * z1)
    if arch.mode == "metrology":
        # the metrology's frame-mean M1 error: the disturbance minus the M1 position, averaged over the frame;
        # read from the M1 position output (the metrology path does not involve the HBDM)
        signal = y[:, :, OUTPUTS.index("m1_position")].mean(axis=1)
    else:
        signal = -y[:, n - 1, OUTPUTS.index("offload")]
    # the command issued at the end of M1 frame j acts from frame j+1: the loop is ctrl * signal with the
    # signal taken one M1 frame after the command (the lifted response already holds that delay)
    return ctrl * signal


def margins_from_response(loop: np.ndarray, nu: np.ndarray) -> tuple[float, float]:
    """(gain margin, phase margin deg) of a loop's response sampled at increasing nu (Nyquist end last).

    Gain margin: min of -1/Re L where Im L changes sign with Re L < 0 (and at the last point if it is real and
    negative); phase margin: min of 180 - |arg L| where |L| crosses 1 (linear interpolation between samples).
    """
    mag = np.abs(loop)
    gm, pm = math.inf, math.inf
    im = loop.imag
    for k in np.flatnonzero(np.sign(im[:-1]) != np.sign(im[1:])):
        t = im[k] / (im[k] - im[k + 1]) if im[k] != im[k + 1] else 0.0
        re = loop.real[k] + t * (loop.real[k + 1] - loop.real[k])
        if re < 0:
            gm = min(gm, -1.0 / re)
    if abs(im[-1]) <= 1e-9 * max(mag[-1], 1e-300) and loop.real[-1] < 0:
        gm = min(gm, -1.0 / loop.real[-1])
    lm = np.log(np.maximum(mag, 1e-300))
    for k in np.flatnonzero(np.sign(lm[:-1]) != np.sign(lm[1:])):
        t = lm[k] / (lm[k] - lm[k + 1])
        z = loop[k] + t * (loop[k + 1] - loop[k])
        pm = min(pm, 180.0 - abs(math.degrees(np.angle(z))))
    return gm, pm


def m1_margins(design: TwoStageDesign, gains: TwoStageGains, arch: Architecture,
               n_points: int = 4000) -> tuple[float, float] | None:
    """Margins of the M1 loop (HBDM closed); None when the M1 loop is off or has no gain."""
    if arch.mode == "off" or gains.m1_gain == 0.0:
        return None
    nyq1 = 0.5 * design.m1_rate_hz
    nu1 = np.unique(np.r_[np.logspace(-5, np.log10(nyq1), n_points // 2), np.linspace(1e-5, nyq1, n_points // 2)])
    return margins_from_response(m1_loop_response(design, gains, arch, nu1), nu1)


@functools.lru_cache(maxsize=32)
def _input_grid(design: TwoStageDesign, f_min: float, n_log: int = N_LOG, n_lin: int = N_LIN):
    """(nu, S_dbar(nu), nu1): input frequencies up to the base Nyquist frequency with the frame-averaged
    disturbance's PSD (pm^2/Hz), and input frequencies of the M1-rate metrology noise up to the M1 Nyquist."""
    nu = frequency_grid(design, f_min, n_log, n_lin)
    s_in = sampled_input_psd(design.input_design(), nu)
    nyq1 = 0.5 * design.m1_rate_hz
    nu1 = np.unique(np.r_[np.logspace(np.log10(f_min), np.log10(nyq1), n_log), np.linspace(f_min, nyq1, n_lin)])
    for a in (nu, s_in, nu1):
        a.flags.writeable = False
    return nu, s_in, nu1


def variances(design: TwoStageDesign, gains: TwoStageGains, arch: Architecture,
              f_min: float = BAND_MIN_HZ) -> dict[str, dict[str, float]]:
    """Output variances (pm^2) per output and source: {output: {disturbance, hbdm_noise, metrology_noise}}.

    Time-averaged over the M1 frame's phases: var = integral over the input's frequencies nu in [f_min,
    Nyquist] of S(nu) mean_i |Y_i(nu)|^2 (the same as the output PSD's integral over all output frequencies).
    """
    lifted = lift(design, gains, arch)
    nu, s_in, nu1 = _input_grid(design, f_min)
    parts = {}
    for source, kind, grid, psd in (
            ("disturbance", W_D, nu, s_in),
            ("hbdm_noise", W_N, nu, np.full(nu.size, 2.0 * design.hbdm_noise_pm**2 * design.tb)),
            ("metrology_noise", W_N1, nu1, np.full(nu1.size, 2.0 * design.metrology_noise_pm**2 * design.t1))):
        power = np.mean(np.abs(_responses(lifted, design, grid, kind)) ** 2, axis=1)  # (n_f, N_OUT)
        parts[source] = np.trapezoid(psd[:, None] * power, x=grid, axis=0)
    return {o: {src: float(v[j]) for src, v in parts.items()} for j, o in enumerate(OUTPUTS)}


def evaluate(design: TwoStageDesign, gains: TwoStageGains, arch: Architecture | str, *,
             f_min: float = BAND_MIN_HZ, margins: bool = True) -> TwoStageResult:
    """Residual WFE, HBDM and M1 stroke (rms, pm) and stability of one design point."""
    arch = Architecture.parse(arch) if isinstance(arch, str) else arch
    name = arch.name
    if arch.mode == "off" or gains.m1_gain == 0.0:  # no M1 loop (a zero-gain integrator is an unreachable pole)
        gains, arch = replace(gains, m1_gain=0.0), Architecture("off", arch.compensation)
    var = variances(design, gains, arch, f_min)
    lifted = lift(design, gains, arch)
    hb = (math.inf, math.inf)
    if margins:
        st = discrete_stability(design.tb, design.tau_s, gains.hbdm_gain, gains.hbdm_leak)
        hb = (st.gain_margin, st.phase_margin_deg) if st.max_pole_radius < 1.0 else (0.0, 0.0)
    return TwoStageResult(
        architecture=name, gains=gains, residual_pm=math.sqrt(sum(var["residual"].values())),
        residual_parts_pm={k: math.sqrt(v) for k, v in var["residual"].items()},
        hbdm_stroke_pm=math.sqrt(sum(var["hbdm_command"].values())),
        m1_stroke_pm=math.sqrt(sum(var["m1_position"].values())),
        spectral_radius=lifted.spectral_radius, hbdm_margins=hb,
        m1_margins=m1_margins(design, gains, arch) if margins else None)


# --------------------------------------------------------------------------- joint tuning
M1_LEAK = 1.0  # the M1 loop is a pure integrator: with a leak it would hand a fixed share of any drift to the HBDM
PARETO_M1_GAINS = (0.01, 0.03, 0.1, 0.3, 0.6)  # M1 gains at which the unsplit pairs' HBDM is re-tuned (scan)


def hbdm_alone(design: TwoStageDesign) -> TwoStageResult:
    """The HBDM alone (M1 off) at its single-loop optimum: ``loop_defaults.sampled_optimum`` of its design inputs
    (this model with M1 off is that sampled model; the tests check it)."""
    from wavedriver_control.model.loop_defaults import rounded, sampled_optimum

    g, lk = rounded(sampled_optimum(design.input_design()))
    return evaluate(design, TwoStageGains(g, lk), Architecture("off"))


def retune_hbdm(design: TwoStageDesign, gains: TwoStageGains, arch: Architecture) -> TwoStageResult:
    """The HBDM's (gain, leak) minimising the pair's residual at this M1 (gain, leak), within the margins.

    Nelder-Mead on (gain, log10(1 - leak)) from ``gains``; unstable points (either loop below the budget's
    margins, or the lifted loop not stable) are refused by an infinite cost.
    """
    from scipy.optimize import minimize

    def cost(p):
        g, lk = float(p[0]), 1.0 - 10.0 ** float(p[1])
        if g <= 0 or not 0.0 <= lk <= 1.0:
            return math.inf
        r = evaluate(design, replace(gains, hbdm_gain=g, hbdm_leak=lk), arch)
        return r.residual_pm if r.stable else math.inf

    x0 = [gains.hbdm_gain, math.log10(max(1.0 - gains.hbdm_leak, 1e-6))]
    best = minimize(cost, x0, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-4, "maxiter": 200,
                                                               "initial_simplex": [x0, [x0[0] * 0.97, x0[1]],
                                                                                   [x0[0], x0[1] - 0.1]]})
    g, lk = float(best.x[0]), 1.0 - 10.0 ** float(best.x[1])
    return evaluate(design, replace(gains, hbdm_gain=g, hbdm_leak=lk), arch)


def max_m1_gain(design: TwoStageDesign, gains: TwoStageGains, arch: Architecture, hi: float = 2.0) -> float:
    """Largest M1 gain (M1 leak as in ``gains``) whose pair is stable with the budget's margins (bisection)."""
    def ok(g):
        return evaluate(design, replace(gains, m1_gain=g), arch).stable

    lo = 0.0
    if ok(hi):
        return hi
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def tune(design: TwoStageDesign = TwoStageDesign()) -> dict:
    """The joint tuning of every architecture (JSON-ready; see :data:`TUNED` and the module docstring).

    Objective 1, the segment residual (the science), over all four gains; objective 2, at the residual optimum, the
    HBDM's stroke rms.  The M1 leak is :data:`M1_LEAK` (drift).

    * off: the HBDM's single-loop optimum (:func:`hbdm_alone`).
    * metrology, offload (no compensation): the residual grows with the M1 gain at every M1 gain scanned, the HBDM
      re-tuned at each (:data:`PARETO_M1_GAINS`): the joint optimum is M1 gain 0, i.e. M1 off; the scan is returned.
    * metrology+split, offload+split: the residual is the HBDM-alone loop's whatever the M1 does, so the HBDM keeps
      its single-loop optimum; the HBDM stroke falls as the M1 gain rises up to the budget's margins
      (:func:`max_m1_gain`), where the M1 gain is set (rounded down to 3 decimals).
    """
    alone = hbdm_alone(design)
    base = alone.gains
    out: dict = {"design": asdict(design), "m1_leak": M1_LEAK, "architectures": {"off": alone.summary()}}
    for name in ("metrology", "offload"):
        arch = Architecture(name)
        scan = [retune_hbdm(design, replace(base, m1_gain=g, m1_leak=M1_LEAK), arch).summary()
                for g in PARETO_M1_GAINS]
        best = min([alone.summary(), *scan], key=lambda r: r["residual_pm"])
        out["architectures"][name] = {**best, "architecture": name, "scan": scan,
                                      "optimum_is_m1_off": best["gains"]["m1_gain"] == 0.0}
    for name in ("metrology+split", "offload+split"):
        arch = Architecture.parse(name)
        g_max = max_m1_gain(design, replace(base, m1_leak=M1_LEAK), arch)
        g = math.floor(g_max * 1000) / 1000
        result = evaluate(design, replace(base, m1_gain=g, m1_leak=M1_LEAK), arch)
        out["architectures"][name] = {**result.summary(), "m1_gain_margin_limit": g_max}
    return out


# tune() of the default design as the default scenario runs it (python -m wavedriver_control.studies.two_stage): the
# HBDM at its node default (loop_defaults.NODE_DEFAULTS, the single-loop optimum), the M1 gain rounded down to 3
# decimals
TUNED = {
    "offload+split": TwoStageGains(hbdm_gain=1.134, hbdm_leak=0.9862, m1_gain=0.824, m1_leak=M1_LEAK),
}


__all__ = ["ARCHITECTURES", "Architecture", "InputError", "Lifted", "TwoStageDesign", "TwoStageGains",
           "TwoStageResult", "evaluate", "frequency_grid", "lift", "m1_loop_response", "m1_margins",
           "margins_from_response", "output_psds"]
