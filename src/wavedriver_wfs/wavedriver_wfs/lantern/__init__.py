"""Photonic-lantern NGS wavefront sensor: geometry, LP modes, coupled-mode and BPM transfer matrices (cached),
telescope injection and the sensor ("pl-achromatic": central wavelength; "pl-dispersed": 5 wavelengths, one
image each; "pl-broadband": the 5 wavelengths summed in one image of 4 ports).

Importing the package is light (no hcipy): the sensor module loads on the first ``make_sensor``, so a
node's parameter table, which the launcher reads before any node starts, costs no hcipy import."""
from __future__ import annotations

from typing import TYPE_CHECKING

from wavedriver_sim.errors import InputError

from .geometry import CENTRAL_WAVELENGTH, PAPER_F_NUMBER, PAPER_WAVELENGTHS, LanternGeometry
from .presets import FLUX_MODES, PRESETS, lantern_geometry

if TYPE_CHECKING:
    from .sensor import PhotonicLanternSensor

LANTERN_WAVELENGTHS = {"pl-achromatic": (CENTRAL_WAVELENGTH,), "pl-dispersed": PAPER_WAVELENGTHS,
                       "pl-broadband": PAPER_WAVELENGTHS}


def make_sensor(name: str, **kwargs) -> PhotonicLanternSensor:
    """Build ``pl-achromatic``, ``pl-dispersed`` or ``pl-broadband``; kwargs go to :class:`PhotonicLanternSensor`
    (geometry: a LanternGeometry or a preset name, preset, numerics, f_number, flux, pupil, modes,
    pixels_per_pupil, svd_cutoff, cache_dir, progress, ...)."""
    if name not in LANTERN_WAVELENGTHS:
        raise InputError(f"lantern sensor must be one of {', '.join(LANTERN_WAVELENGTHS)}; got {name!r}")
    from .sensor import PhotonicLanternSensor
    if name == "pl-broadband":
        kwargs.setdefault("disperse", False)
    return PhotonicLanternSensor(name, LANTERN_WAVELENGTHS[name], **kwargs)


__all__ = ["LanternGeometry", "make_sensor", "LANTERN_WAVELENGTHS", "PAPER_F_NUMBER", "PRESETS", "FLUX_MODES",
           "lantern_geometry"]
