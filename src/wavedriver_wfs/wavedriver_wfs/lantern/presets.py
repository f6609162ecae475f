"""Named lantern geometries ("presets") and per-parameter overrides, validated before any BPM runs.

* ``paper-literal``: the paper's table read literally (geometry.py): taper factor 7.14, so the multimode (MM)
  end is the 125.4 um cladding shrunk to 17.56 um, which guides tens of LP modes in the band.
* ``few-mode``: the same single-mode end, indices and taper length, but a MM end 5.1 um across, the taper factor
  being derived from it (t = 125.4 um / 5.1 um = 24.6).  Rule: a 4-port lantern is lossless only if its MM end
  guides about as many modes as it has ports; with the table's cladding/jacket NA (0.1254) a 5.1 um end has
  V = 3.69 at 545 nm, between the LP11 cutoff (2.405) and the LP21/LP02 cutoff (3.832): LP01 + LP11a/b at the
  central and red wavelengths, LP21/LP02 added at the blue end (about 4 mode orientations on average over
  502.5-587.5 nm).

Overrides (``multimode_diameter`` or ``taper_factor``, ``multimode_na`` or ``n_jacket``, ``n_core``,
``n_cladding``, ``taper_length``) replace the preset's value; SI units (m).  Every error names the CLI flag.
"""
from __future__ import annotations

import dataclasses
import math

from wavedriver_sim.errors import InputError, require

from .geometry import CENTRAL_WAVELENGTH, LanternGeometry

PAPER_LITERAL = "paper-literal"
FEW_MODE = "few-mode"
PRESETS = (PAPER_LITERAL, FEW_MODE)
#: Flux conventions of the sensor: port flux after the lantern's loss, or each wavelength rescaled to its
#: incident share.
FLUX_MODES = ("detected", "incident")
#: MM-end diameter (m) of the few-mode preset.
FEW_MODE_MULTIMODE_DIAMETER = 5.1e-6

#: CLI flag of each override (the library's errors name it).
OVERRIDE_FLAGS = {
    "multimode_diameter": "--mm-diameter-um",
    "taper_factor": "--taper-factor",
    "multimode_na": "--mm-na",
    "n_core": "--n-core",
    "n_cladding": "--n-cladding",
    "n_jacket": "--n-jacket",
    "taper_length": "--taper-length-mm",
}


def _check_positive(name: str, value: float) -> float:
    require(value is not None and math.isfinite(value) and value > 0,
            f"{OVERRIDE_FLAGS[name]} must be a finite number > 0, got {value}")
    return float(value)


def preset_geometry(preset: str) -> LanternGeometry:
    """The preset's geometry without overrides; InputError naming --lantern on an unknown name."""
    require(preset in PRESETS, f"--lantern must be one of {', '.join(PRESETS)}; got {preset!r}")
    base = LanternGeometry()
    if preset == FEW_MODE:
        return dataclasses.replace(base, taper_factor=base.cladding_diameter / FEW_MODE_MULTIMODE_DIAMETER)
    return base


def lantern_geometry(preset: str = PAPER_LITERAL, **overrides: float | None) -> LanternGeometry:
    """Geometry of ``preset`` with ``overrides`` (None values ignored); InputError naming the flag if bad.

    ``multimode_diameter`` (m) sets the taper factor to cladding_diameter / multimode_diameter;
    ``multimode_na`` sets n_jacket = sqrt(n_cladding^2 - NA^2).  Each pair is exclusive.
    """
    unknown = sorted(set(overrides) - set(OVERRIDE_FLAGS))
    require(not unknown, f"unknown lantern parameter(s) {', '.join(unknown)}; known: {', '.join(OVERRIDE_FLAGS)}")
    given = {k: v for k, v in overrides.items() if v is not None}
    for name, value in given.items():
        _check_positive(name, value)
    for a, b in (("multimode_diameter", "taper_factor"), ("multimode_na", "n_jacket")):
        require(not (a in given and b in given),
                f"give {OVERRIDE_FLAGS[a]} or {OVERRIDE_FLAGS[b]}, not both")
    geometry = preset_geometry(preset)
    fields = {k: given[k] for k in ("taper_factor", "n_core", "n_cladding", "n_jacket", "taper_length") if k in given}
    if "multimode_diameter" in given:
        d = given["multimode_diameter"]
        require(d < geometry.cladding_diameter,
                f"--mm-diameter-um must be below the SM-end cladding diameter "
                f"{geometry.cladding_diameter * 1e6:.2f} um, got {d * 1e6:.3g} um")
        fields["taper_factor"] = geometry.cladding_diameter / d
    if "multimode_na" in given:
        n_cladding = fields.get("n_cladding", geometry.n_cladding)
        na = given["multimode_na"]
        require(na < n_cladding, f"--mm-na must be below the cladding index {n_cladding}, got {na}")
        fields["n_jacket"] = math.sqrt(n_cladding**2 - na**2)
    try:
        return dataclasses.replace(geometry, **fields)
    except InputError as err:
        flags = ", ".join(OVERRIDE_FLAGS[k] for k in given) or "--lantern"
        raise InputError(f"lantern geometry ({flags}): {err}") from None


def geometry_record(preset: str, geometry: LanternGeometry) -> dict:
    """JSON record of a lantern: preset name, full geometry (m) and the derived MM-end figures."""
    return {"preset": preset, "geometry": geometry.as_dict(),
            "multimode_diameter_um": 2 * geometry.multimode_radius * 1e6,
            "multimode_na": geometry.multimode_na,
            "multimode_v_at_545nm": geometry.multimode_v_number(CENTRAL_WAVELENGTH),
            "overridden": None if preset not in PRESETS else geometry != preset_geometry(preset)}
