"""The sensor registry: every WFS model by name, and :func:`make_sensor` to build one.

The interface and shared machinery are in :mod:`wavedriver_wfs.sensors.base`; the models
(:mod:`~wavedriver_wfs.sensors.zwfs`, :mod:`~wavedriver_wfs.sensors.pcwfs`, :mod:`~wavedriver_wfs.sensors.mzwfs`,
:mod:`wavedriver_wfs.lantern`) import only that, so adding a sensor is its module plus one entry here.
"""
from __future__ import annotations

from wavedriver_sim.errors import InputError, require
from wavedriver_wfs import lantern
from wavedriver_wfs.sensors.base import BinnedDetectorSensor, OpticalSensor, WavefrontSensor
from wavedriver_wfs.sensors.mzwfs import MachZehnderWFS
from wavedriver_wfs.sensors.pcwfs import PupilChoppingWFS
from wavedriver_wfs.sensors.pupils import make_basis, make_pupil
from wavedriver_wfs.sensors.zwfs import ZernikeWFS

MIN_SIM_PIXELS = 8      # below this the optics are simulated finely and read by a binned detector
BINNED_SIM_PIXELS = 48  # fine sampling for a binned detector (rounded up to a multiple of its pixels)
OPTICAL_SENSORS: dict[str, type[OpticalSensor]] = {
    "zwfs": ZernikeWFS, "pcwfs": PupilChoppingWFS, "mzwfs": MachZehnderWFS}
LANTERN_NAMES = tuple(lantern.LANTERN_WAVELENGTHS)  # pl-achromatic, pl-dispersed
SENSOR_NAMES = (*OPTICAL_SENSORS, *LANTERN_NAMES)


def make_sensor(name: str, pupil: str = "eac1", modes: str = "segments",
                pixels_per_pupil: int | None = None, **kwargs) -> WavefrontSensor:
    """Build a named sensor. ``kwargs`` go to the sensor class (wavelength, svd_cutoff, dot_diameter, ...).

    The photonic-lantern sensors are delegated to :func:`wavedriver_wfs.lantern.make_sensor` (which
    receives ``pupil``, ``modes`` and ``pixels_per_pupil`` too).  A coarse detector (below
    MIN_SIM_PIXELS px/pupil, modes other than segments) is simulated finely and binned.
    """
    if name in LANTERN_NAMES:
        extra = {} if pixels_per_pupil is None else {"pixels_per_pupil": pixels_per_pupil}
        return lantern.make_sensor(name, pupil=pupil, modes=modes, **extra, **kwargs)
    if name not in SENSOR_NAMES:
        raise InputError(f"wfs must be one of {', '.join(SENSOR_NAMES)}; got {name!r}")
    cls = OPTICAL_SENSORS[name]
    pixels = cls.default_pixels_per_pupil if pixels_per_pupil is None else pixels_per_pupil
    if pixels < MIN_SIM_PIXELS and modes != "segments":
        # A coarse detector (e.g. the paper's 3 px/pupil ZWFS): propagate on a fine pupil, bin the pixels.
        require(pixels >= 1, f"pixels-per-pupil must be >= 1, got {pixels}")
        fine = pixels * -(-BINNED_SIM_PIXELS // pixels)
        p = make_pupil(pupil, fine)
        return BinnedDetectorSensor(cls(p, make_basis(p, modes), **kwargs), pixels)
    p = make_pupil(pupil, pixels)
    return cls(p, make_basis(p, modes), **kwargs)
