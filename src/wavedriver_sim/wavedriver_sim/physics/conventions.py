"""The paper's conventions every package shares (no ROS): the sigma_10 requirement, the band edge, the
modal layout of the wavefront vector and the 1D model's noise constant.

Residuals, photon-noise limits and budgets are all integrated over a band starting at 1/(10 min),
and judged against sigma_10 = 10 pm rms per mode.

The 1D error budget's flat measurement-noise PSD is (0.5 / beta)^2 * 8 pm^2/Hz * 10^((mV + 3) / 2.5)
(paper appendix "1D GUI Tutorial", after Douglas et al. 2019): its reference level, magnitude and
beta are the three ``PAPER_1D_NOISE_*`` constants, used by ``wavedriver_control.model.budget`` and by the
``paper-1d`` photometry (``wavedriver_sim.physics.paper_photometry``).
"""
from __future__ import annotations

SIGMA_10_M = 10e-12            # the sigma_10 requirement, m rms per mode
SIGMA_10_PM = SIGMA_10_M * 1e12  # the same in pm rms
BAND_MIN_HZ = 1.0 / 600.0      # lowest frequency of every band: 1 / (10 minutes), Hz
BAND_MAX_HZ = 5.0              # top of the requirement band (the paper's 0.1 s frames' Nyquist), Hz

PAPER_1D_NOISE_PSD_PM2_HZ = 8.0  # 1D model's flat one-sided noise PSD at the reference mV and beta, pm^2/Hz
PAPER_1D_NOISE_MV = -3.0         # its reference V magnitude
PAPER_1D_NOISE_BETA = 0.5        # its reference WFS sensitivity beta (a ZWFS)

# Wavefront vector layout (telescope model, WFS, loops, analysis): the segment modes, piston, tip and tilt of
# each segment in turn (wavedriver_wfs.sensors.pupils.segment_basis), then Zernike tip, tilt, focus (Noll 2-4).
MODES_PER_SEGMENT = 3  # piston, tip, tilt per segment
N_TTF = 3              # Zernike tip, tilt, focus after the segment modes
