"""This package's ``wavedriver`` subcommands: wfs-noise, trade."""
