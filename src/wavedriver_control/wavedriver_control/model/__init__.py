"""Loop models: the 1D error budget, the time-domain loop simulation, loop defaults, requirement limits."""
