"""Many runs at once: the Dask engine, parameter sweeps and the paper's reproduction report."""
