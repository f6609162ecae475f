"""The WFS studies: photon-noise limits, the LGS WFS and photonic-lantern trades, their reproduce rows."""
