"""This package's ``wavedriver`` subcommands: budget, requirements, controllers, gui."""
