"""Wavefront sensors on hcipy: pupils and bases, ZWFS / PCWFS / MZWFS, frame sensor, reconstructor, ideal limit."""
