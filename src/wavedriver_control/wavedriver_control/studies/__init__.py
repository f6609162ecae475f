"""The control studies: controllers on the M1 loop, end-to-end requirements, their reproduce rows."""
