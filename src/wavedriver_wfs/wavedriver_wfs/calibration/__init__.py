"""Calibrated frame sensors cached on disk."""
