"""``python -m residual_mppi_gym.cli``: the ``residual-mppi`` command."""

import sys

from residual_mppi_gym.cli import main

sys.exit(main())
