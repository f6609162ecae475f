"""Photonic-lantern NGS WFS following the common sensor interface (wavedriver_wfs.sensors.base).

Outputs ("images") are the LP01 port fluxes of the four ports, one block of 4 per wavelength: the achromatic
lantern uses the central wavelength only (the paper's), the dispersed lantern 5 wavelengths 502.5-587.5 nm
concatenated, each wavelength receiving 1/5 of the photons entering the pupil; the broadband lantern
(``disperse=False``) sums those 5 blocks into one image of 4 ports (an undispersed lantern integrating the
band).  Units: fraction of the photons entering the pupil.
Flux convention (``flux``): ``detected`` (default, physical) keeps the lantern's loss, so the image sums to the
port throughput (< 1: light not in the port modes is lost); ``incident`` (the paper's) rescales each
wavelength's block of 4 ports, frame by frame, to its share of the photons entering the lantern (1/5 each), so
every frame sums to 1.
The reconstructor divides each image by its own total port flux, subtracts the flat-wavefront signal and applies
the VMM of push-pull pokes (singular-value cutoff 1/30, paper).  Modes: tip, tilt, focus (Noll 2-4), rms-normalised
over the pupil, m rms.
"""
from __future__ import annotations

import functools

import numpy as np

from wavedriver_sim.errors import require
from wavedriver_wfs.sensors.base import DEFAULT_POKE, PupilModes, SensorReconstructor
from wavedriver_wfs.sensors.pupils import make_basis, make_pupil
from wavedriver_wfs.sensors.reconstructor import push_pull_interaction_matrix

from .geometry import PAPER_F_NUMBER, LanternGeometry, check_wavelength
from .injection import Injection, flat_pupil_field, port_projector
from .presets import FLUX_MODES, PAPER_LITERAL, geometry_record, lantern_geometry, preset_geometry
from .transfer import DEFAULT_NUMERICS, LanternNumerics, transfer_matrix

PL_SVD_CUTOFF = 1.0 / 30.0
DEFAULT_PIXELS_PER_PUPIL = 48


class PortFluxReconstructor(SensorReconstructor):
    """Normalise each image by its total port flux (paper), then subtract the normalised flat image."""

    normalisation = "port_flux"


class PhotonicLanternSensor(PupilModes):
    """4-port photonic lantern behind a 6 m telescope at one or several wavelengths (m)."""

    def __init__(self, name: str, wavelengths, geometry: LanternGeometry | str = LanternGeometry(),
                 numerics: LanternNumerics = DEFAULT_NUMERICS, f_number: float = PAPER_F_NUMBER,
                 pupil: str = "circular",
                 modes: str = "ttf", pixels_per_pupil: int = DEFAULT_PIXELS_PER_PUPIL,
                 svd_cutoff: float = PL_SVD_CUTOFF, poke_amplitude: float = DEFAULT_POKE,
                 cache_dir=None, progress: bool = False, batch_size: int = 500, flux: str = "detected",
                 preset: str | None = None, disperse: bool = True):
        require(modes == "ttf",
                f"the 4-port photonic lantern senses tip/tilt/focus only: modes must be 'ttf', got {modes!r}")
        require(0.0 < svd_cutoff < 1.0, f"svd_cutoff must be in (0, 1), got {svd_cutoff}")
        require(poke_amplitude > 0, f"poke_amplitude must be > 0 m rms, got {poke_amplitude}")
        require(flux in FLUX_MODES, f"flux must be one of {', '.join(FLUX_MODES)}; got {flux!r}")
        if isinstance(geometry, str):  # a preset name
            preset, geometry = geometry, lantern_geometry(geometry)
        elif preset is None:
            preset = PAPER_LITERAL if geometry == preset_geometry(PAPER_LITERAL) else "custom"
        self.name = name
        self.flux = flux
        self.disperse = bool(disperse)
        self.preset: str = preset
        self.wavelengths = tuple(check_wavelength(float(w)) for w in np.atleast_1d(wavelengths))
        require(len(self.wavelengths) >= 1, "at least one wavelength is needed")
        self.geometry = geometry
        self.numerics = numerics
        self.injection = Injection(f_number)
        self.pupil = make_pupil(pupil, pixels_per_pupil)
        self.basis = make_basis(self.pupil, modes)
        self.svd_cutoff = float(svd_cutoff)
        self.poke_amplitude = float(poke_amplitude)
        self.batch_size = int(batch_size)
        inside = self.pupil.inside
        self._inside = inside
        self._modes_in = self.basis.modes[:, inside]
        self._field0 = flat_pupil_field(self.pupil.grid, inside)  # unit-power flat field
        self.transfer = [transfer_matrix(geometry, wl, numerics, cache_dir, progress) for wl in self.wavelengths]
        # fold the 1/n_wavelengths flux split into the projectors (amplitude sqrt)
        split = 1.0 / np.sqrt(len(self.wavelengths))
        self._projectors = [split * port_projector(tm, self.pupil.grid, inside, self.injection) for tm in self.transfer]

    # --- interface ---------------------------------------------------------------------------------------------
    @property
    def wavelength(self) -> float:
        """Central wavelength (m)."""
        return float(np.mean(self.wavelengths))

    @property
    def n_ports(self) -> int:
        return self.geometry.n_ports

    @property
    def n_pixels(self) -> int:
        return self.n_ports * (len(self.wavelengths) if self.disperse else 1)

    def images(self, coeffs: np.ndarray) -> np.ndarray:
        """Noiseless port fluxes (n, 4 * n_wavelengths), fraction of pupil photons, for coeffs (n, 3) m rms.

        ``flux`` incident: each wavelength block divided by its own sum and by n_wavelengths; ``disperse`` False:
        the blocks summed (n, 4)."""
        coeffs = self._coefficients(coeffs)
        out = np.empty((coeffs.shape[0], self.n_ports * len(self.wavelengths)))
        for i in range(0, coeffs.shape[0], self.batch_size):
            opd = coeffs[i:i + self.batch_size] @ self._modes_in  # (b, n_inside) m
            for j, (wl, q) in enumerate(zip(self.wavelengths, self._projectors)):
                field = self._field0 * np.exp(1j * (2 * np.pi / wl) * opd)
                out[i:i + len(opd), 4 * j:4 * j + 4] = np.abs(field @ q.T) ** 2
        if self.flux == "incident":
            blocks = out.reshape(out.shape[0], len(self.wavelengths), self.n_ports)
            blocks /= blocks.sum(axis=2, keepdims=True) * len(self.wavelengths)
        if not self.disperse:
            return out.reshape(out.shape[0], len(self.wavelengths), self.n_ports).sum(axis=1)
        return out

    @functools.cached_property
    def reference_image(self) -> np.ndarray:
        return self.images(np.zeros((1, self.n_modes)))[0]

    def normalised_signal(self, coeffs: np.ndarray) -> np.ndarray:
        """images / total port flux - flat normalised image, for push-pull calibration."""
        img = self.images(coeffs)
        ref = self.reference_image
        return img / img.sum(axis=1, keepdims=True) - ref / ref.sum()

    @functools.cached_property
    def reconstructor(self) -> PortFluxReconstructor:
        im = push_pull_interaction_matrix(self.normalised_signal, self.n_modes, self.poke_amplitude)
        ref = self.reference_image
        return PortFluxReconstructor(ref / ref.sum(), im, self.svd_cutoff)

    def photon_noise_per_frame(self, photons: float) -> np.ndarray:
        """Linearised per-mode photon-noise std (m rms) of one frame at a flat wavefront for ``photons`` per frame.

        Poisson port counts divided by their measured sum have covariance (diag(p) - p p^T) / N (p: normalised
        flat image, N: expected total port counts); the VMM maps it to modal covariance C Sigma C^T.
        """
        require(photons > 0, f"photons per frame must be > 0, got {photons}")
        ref = self.reference_image
        p = ref / ref.sum()
        cov = (np.diag(p) - np.outer(p, p)) / (photons * ref.sum())
        c = self.reconstructor.linear.command_matrix
        return np.sqrt(np.diag(c @ cov @ c.T))

    @property
    def throughput(self) -> float:
        """Flat-wavefront fraction of pupil photons in the image (all wavelengths): 1 for ``flux`` incident."""
        return float(self.reference_image.sum())

    @functools.cached_property
    def port_throughput_per_wavelength(self) -> np.ndarray:
        """(n_wavelengths,) flat-wavefront fraction of each wavelength's pupil photons reaching the ports."""
        return np.array([float(np.sum(np.abs(q @ self._field0) ** 2)) * len(self.wavelengths)
                         for q in self._projectors])

    @property
    def wavelength_fractions(self) -> np.ndarray:
        """(n_wavelengths,) flat-image fraction of the pupil photons detected at each wavelength."""
        if self.flux == "incident":
            return np.full(len(self.wavelengths), 1.0 / len(self.wavelengths))
        return self.port_throughput_per_wavelength / len(self.wavelengths)

    @property
    def port_throughput(self) -> float:
        """Flat-wavefront fraction of pupil photons reaching the ports (physical, whatever ``flux``)."""
        return float(np.mean(self.port_throughput_per_wavelength))

    def lantern_record(self) -> dict:
        """JSON: ``lantern`` (preset + geometry), ``f_number``, ``flux``."""
        return {"lantern": geometry_record(self.preset, self.geometry), "f_number": self.injection.f_number,
                "flux": self.flux}

    def image_panels(self, image: np.ndarray) -> list[np.ndarray]:
        """One (n_wavelengths, 4) panel of port fluxes (rows: wavelengths, columns: centre, outer 0/120/240 deg);
        (1, 4) for the broadband lantern."""
        return [np.asarray(image).reshape(-1, self.n_ports)]
