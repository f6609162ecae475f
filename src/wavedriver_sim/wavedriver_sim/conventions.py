"""The paper's conventions every package shares (no ROS): the sigma_10 requirement and the band edge.

Residuals, photon-noise limits and budgets are all integrated over a band starting at 1/(10 min),
and judged against sigma_10 = 10 pm rms per mode.
"""
from __future__ import annotations

SIGMA_10_M = 10e-12            # the sigma_10 requirement, m rms per mode
SIGMA_10_PM = SIGMA_10_M * 1e12  # the same in pm rms
BAND_MIN_HZ = 1.0 / 600.0      # lowest frequency of every band: 1 / (10 minutes), Hz
