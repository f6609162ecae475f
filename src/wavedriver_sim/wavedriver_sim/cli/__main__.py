"""``python -m wavedriver_sim.cli``: the ``wavedriver`` command."""
import sys

from wavedriver_sim.cli.main import main

sys.exit(main())
