"""Linear least-squares modal reconstructor shared by every WFS model.

The usual AO procedure: push-pull pokes of each mode give an interaction matrix of
differential signals, a truncated pseudo-inverse gives the command matrix, and a
vector-matrix multiply (VMM) turns a differential signal into modal coefficients.
Coefficients are metres rms over the pupil; signals are whatever the sensor reports
(normalised intensities, port fluxes, ...).
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from wavedriver_sim.errors import require


def push_pull_interaction_matrix(
    signal: Callable[[np.ndarray], np.ndarray], n_modes: int, amplitude: float
) -> np.ndarray:
    """Interaction matrix (n_signals, n_modes) from +/- ``amplitude`` pokes (m rms) of each mode.

    ``signal(coeffs)`` maps a batch of coefficient vectors (n, n_modes) to signals (n, n_signals).
    Column j is (signal(+a e_j) - signal(-a e_j)) / (2 a), so it is the slope per metre rms.
    """
    require(n_modes >= 1, f"n_modes must be >= 1, got {n_modes}")
    require(amplitude > 0, f"poke amplitude must be > 0 m rms, got {amplitude}")
    pokes = np.eye(n_modes) * amplitude
    plus = np.asarray(signal(pokes))
    minus = np.asarray(signal(-pokes))
    return ((plus - minus) / (2.0 * amplitude)).T


class LinearReconstructor:
    """Truncated-SVD pseudo-inverse of an interaction matrix, applied as a VMM.

    ``svd_cutoff`` is relative: singular values below ``svd_cutoff * s_max`` are dropped.
    """

    def __init__(self, interaction_matrix: np.ndarray, svd_cutoff: float = 1e-3):
        require(0.0 < svd_cutoff < 1.0, f"svd_cutoff must be in (0, 1), got {svd_cutoff}")
        im = np.asarray(interaction_matrix, dtype=float)
        require(im.ndim == 2, f"interaction matrix must be 2-D, got shape {im.shape}")
        u, s, vt = np.linalg.svd(im, full_matrices=False)
        keep = s >= svd_cutoff * s[0]
        self.interaction_matrix = im
        self.singular_values = s
        self.n_kept = int(keep.sum())
        self.command_matrix = (vt[keep].T / s[keep]) @ u[:, keep].T  # (n_modes, n_signals)

    @property
    def n_modes(self) -> int:
        return self.command_matrix.shape[0]

    def reconstruct(self, differential_signal: np.ndarray) -> np.ndarray:
        """Modal coefficients (..., n_modes) in m rms from differential signals (..., n_signals)."""
        return np.asarray(differential_signal) @ self.command_matrix.T


NORMALISATIONS = ("photons", "port_flux")


def normalised_images(kind: str, images_in_photons: np.ndarray, photons: float, reference: np.ndarray) -> np.ndarray:
    """Detector counts -> a sensor's normalised images: ``photons`` divides by the expected photons per
    frame (ZWFS, PCWFS, MZWFS: fraction of the pupil photons), ``port_flux`` by each image's own total
    (the photonic lantern; an all-dark image becomes ``reference``, the flat signal: zero differential)."""
    if kind == "photons":
        return np.asarray(images_in_photons) / photons
    require(kind == "port_flux", f"normalisation must be one of {', '.join(NORMALISATIONS)}; got {kind!r}")
    img = np.asarray(images_in_photons, dtype=float)
    total = img.sum(axis=-1, keepdims=True)
    return np.where(total > 0, img / np.where(total > 0, total, 1.0), reference)
