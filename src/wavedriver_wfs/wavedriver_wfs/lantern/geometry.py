"""Design parameters of the 4-port photonic lantern (paper table "4-port simulated PL design parameters").

Geometry interpretation (the paper gives one set of dimensions and a taper factor; this is how we read it):

* The table's core diameter (3.54 um), core-to-core spacing (27.4 um) and cladding diameter (125.4 um) are the
  dimensions at the **single-mode (SM) end**: they describe four standard-looking single-mode fibres, one central
  core and three at 120 degrees, 27.4 um from the centre, inside one 125.4 um cladding.  The paper's single-mode
  condition is applied to these ports, which fixes the core diameter.
* The lantern is a linear taper of length L = 10 mm in which every transverse dimension shrinks by the taper
  factor t = 7.14 towards the **multimode (MM) end**: cladding diameter 125.4/7.14 = 17.56 um, core spacing
  27.4/7.14 = 3.84 um, core diameter 3.54/7.14 = 0.50 um.  At the MM end the former cladding (n = 1.4584) is the
  multimode core and the low-index jacket (n = 1.4530, taken as infinite) is its cladding; the vestigial SM cores
  are too small to guide on their own (V ~ 0.33) and barely perturb the MM modes.
* z = 0 is the MM end (light enters), z = L the SM end; the scale factor s(z) of all transverse dimensions relative
  to the SM end grows linearly from 1/t to 1 (lightbeam-style linear taper).
* Single-mode check: with the table's 3.54 um cores and NA 0.117 the port V number is 2.59 at 502.5 nm and 2.22 at
  587.5 nm, so LP11 is (weakly) guided below 541.9 nm: the design is single-mode at the central wavelength
  (V = 2.391 at 545 nm, which is what 3.54 um corresponds to) but not over the whole band.  The dataclass therefore
  enforces V < 2.405 at ``design_wavelength`` (545 nm) and :func:`single_mode_table` reports the band; the ports
  are modelled by their LP01 mode (the detected "port flux" is the LP01 power of each core).
* Refractive indices are taken constant over wavelength (no material dispersion), as given in the table; they are
  accepted only inside the Bessell V passband, 470-700 nm.

Lengths in metres.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from wavedriver_sim.errors import require

#: First zero of J0: the LP11 cutoff of a step-index fibre (single-mode if V < this).
LP11_CUTOFF_V = 2.404825557695773
#: Wavelength range (m) over which the table's constant V-band refractive indices are accepted.
VALID_WAVELENGTHS = (470e-9, 700e-9)
#: Paper's dispersed-mode band: five evenly spaced single-wavelength simulations (m).
PAPER_WAVELENGTHS = tuple(float(w) for w in np.linspace(502.5e-9, 587.5e-9, 5))
#: Central wavelength of the band, used for the "achromatic" lantern (m).
CENTRAL_WAVELENGTH = 545e-9
#: Paper's injection f-number onto the multimode end.
PAPER_F_NUMBER = 5.656


def check_wavelength(wavelength: float, name: str = "wavelength") -> float:
    """Return ``wavelength`` (m) or raise InputError if outside the indices' validity range."""
    lo, hi = VALID_WAVELENGTHS
    require(
        np.isfinite(wavelength) and lo <= wavelength <= hi,
        f"{name} must be within {lo * 1e9:.0f}-{hi * 1e9:.0f} nm (validity of the lantern's V-band refractive "
        f"indices), got {wavelength * 1e9:.2f} nm",
    )
    return float(wavelength)


@dataclass(frozen=True)
class LanternGeometry:
    """4-port lantern: one central and three outer cores at 120 degrees; dimensions at the SM end (m).

    Validated on construction: taper factor > 1, positive sizes, n_core > n_cladding > n_jacket >= 1, cores inside
    the cladding and not overlapping, and ports single-mode (V < 2.405) at ``design_wavelength``.
    """

    core_diameter: float = 3.54e-6
    core_spacing: float = 27.4e-6
    cladding_diameter: float = 125.4e-6
    taper_length: float = 10_000e-6
    taper_factor: float = 7.14
    n_core: float = 1.4631
    n_cladding: float = 1.4584
    n_jacket: float = 1.4530
    design_wavelength: float = CENTRAL_WAVELENGTH

    def __post_init__(self) -> None:
        require(self.taper_factor > 1.0,
                f"taper_factor must be > 1 (SM end larger than MM end), got {self.taper_factor}")
        for name in ("core_diameter", "core_spacing", "cladding_diameter", "taper_length"):
            value = getattr(self, name)
            require(np.isfinite(value) and value > 0, f"{name} must be > 0 m, got {value}")
        require(self.n_jacket >= 1.0, f"n_jacket must be >= 1, got {self.n_jacket}")
        require(
            self.n_core > self.n_cladding > self.n_jacket,
            f"indices must satisfy n_core > n_cladding > n_jacket, "
            f"got {self.n_core}, {self.n_cladding}, {self.n_jacket}",
        )
        require(
            self.core_spacing > self.core_diameter,
            f"core_spacing ({self.core_spacing * 1e6:.2f} um) must exceed "
            f"core_diameter ({self.core_diameter * 1e6:.2f} um)",
        )
        require(
            self.core_spacing + self.core_diameter / 2 < self.cladding_diameter / 2,
            f"outer cores must lie inside the cladding: core_spacing + core radius < cladding radius "
            f"({self.cladding_diameter / 2 * 1e6:.2f} um), "
            f"got {(self.core_spacing + self.core_diameter / 2) * 1e6:.2f} um",
        )
        check_wavelength(self.design_wavelength, "design_wavelength")
        v = self.port_v_number(self.design_wavelength)
        require(
            v < LP11_CUTOFF_V,
            f"ports are not single-mode: V = {v:.3f} >= {LP11_CUTOFF_V:.3f} (first zero of J0) at design_wavelength "
            f"{self.design_wavelength * 1e9:.1f} nm; reduce core_diameter below "
            f"{2 * LP11_CUTOFF_V / (2 * math.pi / self.design_wavelength * self.port_na) * 1e6:.3f} um",
        )

    # --- derived quantities -------------------------------------------------------------------------------------
    @property
    def port_na(self) -> float:
        """Numerical aperture of the SM cores, sqrt(n_core^2 - n_cladding^2)."""
        return math.sqrt(self.n_core**2 - self.n_cladding**2)

    @property
    def multimode_na(self) -> float:
        """Numerical aperture of the MM end (cladding in jacket), sqrt(n_cladding^2 - n_jacket^2)."""
        return math.sqrt(self.n_cladding**2 - self.n_jacket**2)

    @property
    def multimode_radius(self) -> float:
        """Radius (m) of the multimode end: cladding radius / taper factor."""
        return self.cladding_diameter / 2 / self.taper_factor

    def port_v_number(self, wavelength: float) -> float:
        """V = 2 pi / lambda * r_core * NA of a port at the SM end."""
        return 2 * math.pi / wavelength * self.core_diameter / 2 * self.port_na

    def multimode_v_number(self, wavelength: float) -> float:
        """V number of the MM end (radius cladding/2/t, NA of cladding vs jacket)."""
        return 2 * math.pi / wavelength * self.multimode_radius * self.multimode_na

    def scale(self, z: float | np.ndarray) -> float | np.ndarray:
        """Transverse scale relative to the SM end at distance z (m) from the MM end: 1/t at z=0, 1 at z=L."""
        frac = np.clip(np.asarray(z, dtype=float) / self.taper_length, 0.0, 1.0)
        out = 1.0 / self.taper_factor + (1.0 - 1.0 / self.taper_factor) * frac
        return float(out) if np.ndim(out) == 0 else out

    def core_offsets(self) -> np.ndarray:
        """(4, 2) core centres (m) at the SM end: centre, then outer cores at 0, 120, 240 degrees from +x."""
        angles = np.deg2rad([0.0, 120.0, 240.0])
        outer = self.core_spacing * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        return np.vstack([np.zeros((1, 2)), outer])

    @property
    def n_ports(self) -> int:
        return 4

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def single_mode_table(geometry: LanternGeometry, wavelengths=PAPER_WAVELENGTHS) -> list[dict]:
    """Port V number vs the first zero of J0 at each wavelength (m): list of dicts with V and single_mode."""
    rows = []
    for wl in wavelengths:
        check_wavelength(wl)
        v = geometry.port_v_number(wl)
        rows.append({"wavelength_nm": wl * 1e9, "V": v, "single_mode": bool(v < LP11_CUTOFF_V)})
    return rows


def single_mode_cutoff_wavelength(geometry: LanternGeometry) -> float:
    """Wavelength (m) below which the ports guide LP11 (V crosses 2.405)."""
    return 2 * math.pi * geometry.core_diameter / 2 * geometry.port_na / LP11_CUTOFF_V


def format_single_mode_table(geometry: LanternGeometry, wavelengths=PAPER_WAVELENGTHS) -> str:
    """Human-readable single-mode check of the ports."""
    lines = [
        f"Port single-mode check: core diameter {geometry.core_diameter * 1e6:.2f} um, NA {geometry.port_na:.4f}, "
        f"LP11 cutoff V = {LP11_CUTOFF_V:.3f} (first zero of J0)"
    ]
    for row in single_mode_table(geometry, wavelengths):
        verdict = "single-mode" if row["single_mode"] else "LP11 guided (NOT single-mode)"
        lines.append(f"  {row['wavelength_nm']:7.2f} nm  V = {row['V']:.3f}  {verdict}")
    lines.append(f"  ports single-mode for wavelengths > {single_mode_cutoff_wavelength(geometry) * 1e9:.1f} nm")
    return "\n".join(lines)
