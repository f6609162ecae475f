"""LGS spacecraft formation flying with the telescope, and the LGS-minus-NGS wavefront it causes.

Frame: telescope pupil at the origin, z along the telescope axis towards the NGS (at infinity).
The LGS sits nominally on axis at range R0; its offset from that point is (x, y, z) in m
(z > 0: farther away).  All angles in rad, wavefront coefficients in m rms on Noll-normalised
Zernikes over the full circular pupil of diameter D: Z2 = 2 rho cos(phi) (tip, x),
Z3 = 2 rho sin(phi) (tilt, y), Z4 = sqrt(3) (2 rho^2 - 1) (focus).

Wavefront of the LGS relative to the NGS (geometric optics, W = path from the source to the
pupil point minus the path to the pupil centre; the NGS plane wave has W = 0).  For a source
at lateral position s and range R >> D, with pupil point r = (D/2) rho:
    W(r) = |r - s|^2 / (2R) - |s|^2 / (2R) = (D^2 / (8R)) rho^2 - (D / (2R)) rho (s . u_phi)
Projecting on the Zernikes (rho^2 = (Z4/sqrt 3 + 1)/2, rho cos phi = Z2/2):
    tip   a2 = -(s_x / R) D/4,   tilt a3 = -(s_y / R) D/4    (angle theta = s/R, times D/4),
    focus a4 = D^2 / (16 sqrt(3) R)   (the sag D^2/(8R) PV of the spherical wave; rms = PV/(2 sqrt 3)).
The WFS is calibrated on the LGS at its nominal position, so the spacecraft model reports the
changes: a2, a3 from the lateral offset, and Delta a4 = D^2/(16 sqrt 3) (1/R - 1/R0)
= -D^2 (R - R0) / (16 sqrt(3) R R0): moving the LGS away lowers the focus term.  The sign of W
is a convention (some WFS codes use the opposite); the magnitudes are not.

Default range: the "quarter-wave curvature" sizing, R0 = D^2 / (2 lambda), the range at which
the spherical-wave sag D^2/(8 R0) equals lambda/4 PV; 36 000 km for D = 6 m, lambda = 500 nm
(the tens-of-thousands-of-km separation of Douglas et al. 2019).  At R0 the static focus is
lambda/(8 sqrt 3) = 36 nm rms (calibrated out); 1 m of range change moves it by ~1e-15 m.

Relative motion (per axis, deterministic given the seed):
* a disturbance acceleration, uniform in [-accel_max, accel_max] and held for accel_hold_s,
  stands for the residual after the nominal thrust profile (differential solar pressure on a
  small spacecraft, thruster noise: ~1e-8..1e-7 m/s^2).  The L2 gravity gradient over a
  36 000 km baseline (~n^2 R0 ~ 1e-6 m/s^2) must be cancelled by that nominal profile and is
  not modelled.
* impulsive station-keeping burns every burn_period_s aim the spacecraft at the box centre for
  the next burn (dv sets v = -p / burn_period_s, with a Gaussian execution error), and an extra
  burn is made at the end of any step that leaves the control box.
Between events the motion is propagated exactly (constant acceleration).  Time is kept in
integer nanoseconds so event times do not drift.  The defaults are illustrative, not from the
paper, which does not model the formation.

LGS flux: Gaussian beam (see ``photometry``); the telescope sees the irradiance at range R with
the transmitter's pointing error e (first-order Gauss-Markov per axis, sigma and correlation
time configurable): flux relative to nominal = (R0/R)^2 exp(-2 |e|^2 / (theta/2)^2).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wavedriver_sim.errors import require
from wavedriver_sim.physics import photometry

SQRT3 = np.sqrt(3.0)
NS = 1_000_000_000


def quarter_wave_range(diameter_m: float, wavelength_m: float) -> float:
    """Range (m) at which a point source's sag D^2/(8R) over the pupil is lambda/4 PV."""
    require(np.isfinite(diameter_m) and diameter_m > 0.0, f"diameter_m must be > 0 m, got {diameter_m}")
    require(np.isfinite(wavelength_m) and wavelength_m > 0.0, f"wavelength_m must be > 0 m, got {wavelength_m}")
    return diameter_m**2 / (2.0 * wavelength_m)


def tip_tilt_from_offset(offset_xy_m, range_m: float, diameter_m: float) -> np.ndarray:
    """Noll Z2, Z3 coefficients (m rms) of a source offset laterally by (x, y) at range R."""
    require(math.isfinite(range_m) and range_m > 0.0, "range_m must be > 0 m, got {}", range_m)
    return -np.asarray(offset_xy_m, dtype=float) / range_m * (diameter_m / 4.0)


def focus_from_range(range_m: float, diameter_m: float) -> float:
    """Noll Z4 coefficient (m rms) of a point source at range R relative to one at infinity."""
    require(np.isfinite(range_m) and range_m > 0.0, f"range_m must be > 0 m, got {range_m}")
    return diameter_m**2 / (16.0 * SQRT3 * range_m)


def focus_change(range_m: float, reference_range_m: float, diameter_m: float) -> float:
    """Change of the Z4 coefficient (m rms) when the source moves from the reference range."""
    require(range_m > 0.0 and reference_range_m > 0.0, "range_m and reference_range_m must be > 0 m")
    return -diameter_m**2 * (range_m - reference_range_m) / (16.0 * SQRT3 * range_m * reference_range_m)


@dataclass(frozen=True)
class FormationConfig:
    """Parameters of the LGS formation (SI units); defaults are illustrative (see module doc)."""

    diameter_m: float = 6.0
    wavelength_m: float = 500e-9  # WFS wavelength used for the default range
    range_m: float | None = None  # nominal range R0; None -> D^2 / (2 lambda)
    accel_max_m_s2: float = 1e-7
    accel_hold_s: float = 60.0
    burn_period_s: float = 600.0
    burn_dv_error_m_s: float = 1e-5  # 1 sigma per axis
    box_half_width_m: float = 0.05  # lateral control box (each of x, y)
    range_box_half_width_m: float = 0.05
    laser_power_w: float = 1.0
    laser_wavelength_m: float = 500e-9
    laser_divergence_full_rad: float = 20e-6  # 1/e^2 full angle
    pointing_jitter_rad: float = 1e-6  # 1 sigma per axis
    pointing_corr_s: float = 10.0

    def __post_init__(self) -> None:
        for name in ("diameter_m", "wavelength_m", "accel_hold_s", "burn_period_s", "box_half_width_m",
                     "range_box_half_width_m", "laser_power_w", "laser_wavelength_m",
                     "laser_divergence_full_rad", "pointing_corr_s"):
            v = getattr(self, name)
            require(np.isfinite(v) and v > 0.0, f"{name} must be > 0, got {v}")
        for name in ("accel_max_m_s2", "burn_dv_error_m_s", "pointing_jitter_rad"):
            v = getattr(self, name)
            require(np.isfinite(v) and v >= 0.0, f"{name} must be >= 0, got {v}")
        if self.range_m is not None:
            require(np.isfinite(self.range_m) and self.range_m > 100.0 * self.diameter_m,
                    f"range_m must be > 100 diameters (far field), got {self.range_m}")

    @property
    def nominal_range_m(self) -> float:
        return quarter_wave_range(self.diameter_m, self.wavelength_m) if self.range_m is None else self.range_m


@dataclass(frozen=True)
class FormationState:
    """Snapshot of the formation.  zernike_m = (tip, tilt, focus) changes, m rms, Noll 2, 3, 4."""

    t_s: float
    offset_m: np.ndarray  # (x, y, z) from the nominal LGS position
    velocity_m_s: np.ndarray
    range_m: float
    zernike_m: np.ndarray
    pointing_error_rad: np.ndarray  # (2,)
    flux_factor: float  # LGS photon rate / nominal on-axis rate at R0
    lgs_magnitude: float  # apparent V magnitude (photon-rate equivalent)
    n_burns: int


class LGSFormation:
    """Steppable LGS relative-motion model: ``step(dt)`` then ``state()``; usable from a node."""

    def __init__(self, config: FormationConfig, rng: np.random.Generator) -> None:
        require(isinstance(rng, np.random.Generator), "rng must be a numpy.random.Generator")
        self.config = config
        # Independent streams, so the trajectory does not depend on how time is stepped.
        self._rng_accel, self._rng_burn, self._rng_point = rng.spawn(3)
        c = config
        self._t_ns = 0
        self._n_burns = self._n_accel = self._n_sched = 0
        self._hold_ns = int(round(c.accel_hold_s * NS))
        self._period_ns = int(round(c.burn_period_s * NS))
        # The state is kept as Python floats (position, velocity, acceleration per axis; pointing error
        # per axis): the same IEEE operations as on numpy 3-vectors, without their per-call overhead.
        self._p = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._a = self._rng_accel.uniform(-c.accel_max_m_s2, c.accel_max_m_s2, 3).tolist()
        self._e = [n * c.pointing_jitter_rad for n in self._rng_point.standard_normal(2).tolist()]
        self._r0 = c.nominal_range_m
        self._flux0 = photometry.laser_irradiance(c.laser_power_w, c.laser_divergence_full_rad, self._r0)

    def _propagate(self, dt: float) -> None:
        p, v, a = self._p, self._v, self._a
        for i in range(3):
            p[i] += v[i] * dt + 0.5 * a[i] * dt * dt
            v[i] += a[i] * dt

    def _burn(self) -> None:
        c = self.config
        dv_error = self._rng_burn.normal(0.0, c.burn_dv_error_m_s, 3).tolist()
        self._v = [-p / c.burn_period_s + n for p, n in zip(self._p, dv_error)]
        self._n_burns += 1

    def step(self, dt: float) -> FormationState:
        """Advance by dt seconds (> 0) and return the new state."""
        require(math.isfinite(dt) and dt > 0.0, "dt must be > 0 s, got {}", dt)
        step_ns = int(round(dt * NS))
        require(step_ns >= 1, "dt must be >= 1 ns, got {}", dt)
        t_end = self._t_ns + step_ns
        while True:
            next_accel = (self._n_accel + 1) * self._hold_ns
            next_burn = (self._n_sched + 1) * self._period_ns
            t_ev = min(next_accel, next_burn)
            if t_ev > t_end:
                break
            self._propagate((t_ev - self._t_ns) / NS)
            self._t_ns = t_ev
            if t_ev == next_accel:
                self._n_accel += 1
                c = self.config
                self._a = self._rng_accel.uniform(-c.accel_max_m_s2, c.accel_max_m_s2, 3).tolist()
            if t_ev == next_burn:
                self._n_sched += 1
                self._burn()
        self._propagate((t_end - self._t_ns) / NS)
        c = self.config
        x, y, z = self._p
        if max(abs(x), abs(y)) > c.box_half_width_m or abs(z) > c.range_box_half_width_m:
            self._burn()
        phi = math.exp(-step_ns / NS / c.pointing_corr_s)
        kick = math.sqrt(1.0 - phi * phi) * c.pointing_jitter_rad
        self._e = [phi * e + kick * n for e, n in zip(self._e, self._rng_point.standard_normal(2).tolist())]
        self._t_ns = t_end
        return self.state()

    def state(self) -> FormationState:
        c = self.config
        x, y, z = self._p
        r = self._r0 + z
        tt = tip_tilt_from_offset((x, y), r, c.diameter_m)
        focus = focus_change(r, self._r0, c.diameter_m)
        e = math.hypot(*self._e)
        irr = photometry.laser_irradiance(c.laser_power_w, c.laser_divergence_full_rad, r, pointing_error_rad=e)
        mag = photometry.irradiance_magnitude(irr, c.laser_wavelength_m)
        return FormationState(t_s=self._t_ns / NS, offset_m=np.array(self._p), velocity_m_s=np.array(self._v),
                              range_m=r, zernike_m=np.array([tt[0], tt[1], focus]),
                              pointing_error_rad=np.array(self._e), flux_factor=irr / self._flux0,
                              lgs_magnitude=mag, n_burns=self._n_burns)


def simulate_formation(duration_s: float, dt: float, config: FormationConfig | None = None, *,
                       rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Time series of the formation sampled every dt for duration_s (n = round(duration/dt) steps).

    Returns arrays: t_s (n,), offset_m (n, 3), zernike_m (n, 3), flux_factor (n,), range_m (n,).
    """
    require(np.isfinite(duration_s) and duration_s > 0.0, f"duration_s must be > 0 s, got {duration_s}")
    require(np.isfinite(dt) and 0.0 < dt <= duration_s, f"dt must be in (0, duration_s] s, got {dt}")
    model = LGSFormation(config or FormationConfig(), rng)
    n = int(round(duration_s / dt))
    out = {"t_s": np.empty(n), "offset_m": np.empty((n, 3)), "zernike_m": np.empty((n, 3)),
           "flux_factor": np.empty(n), "range_m": np.empty(n)}
    for k in range(n):
        s = model.step(dt)
        out["t_s"][k], out["offset_m"][k], out["zernike_m"][k] = s.t_s, s.offset_m, s.zernike_m
        out["flux_factor"][k], out["range_m"][k] = s.flux_factor, s.range_m
    return out
