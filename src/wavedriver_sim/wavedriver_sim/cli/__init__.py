"""The ``wavedriver`` command: its entry point and this package's subcommands."""
