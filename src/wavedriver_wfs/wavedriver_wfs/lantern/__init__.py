"""Photonic-lantern NGS wavefront sensor: geometry, our own BPM, LP modes, cached transfer matrices,
telescope injection and the sensor ("pl-achromatic": central wavelength; "pl-dispersed": 5 wavelengths)."""
from __future__ import annotations

from wavedriver_sim.errors import InputError

from .geometry import CENTRAL_WAVELENGTH, PAPER_WAVELENGTHS, LanternGeometry
from .presets import PRESETS, lantern_geometry
from .sensor import FLUX_MODES, PhotonicLanternSensor

LANTERN_WAVELENGTHS = {"pl-achromatic": (CENTRAL_WAVELENGTH,), "pl-dispersed": PAPER_WAVELENGTHS}


def make_sensor(name: str, **kwargs) -> PhotonicLanternSensor:
    """Build ``pl-achromatic`` or ``pl-dispersed``; kwargs go to :class:`PhotonicLanternSensor`
    (geometry: a LanternGeometry or a preset name, preset, numerics, f_number, flux, pupil, modes,
    pixels_per_pupil, svd_cutoff, cache_dir, progress, ...)."""
    if name not in LANTERN_WAVELENGTHS:
        raise InputError(f"lantern sensor must be one of {', '.join(LANTERN_WAVELENGTHS)}; got {name!r}")
    return PhotonicLanternSensor(name, LANTERN_WAVELENGTHS[name], **kwargs)


__all__ = ["LanternGeometry", "PhotonicLanternSensor", "make_sensor", "LANTERN_WAVELENGTHS", "PRESETS", "FLUX_MODES",
           "lantern_geometry"]
