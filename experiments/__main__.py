"""``python -m experiments run|report ...`` (see :mod:`experiments.cli`)."""

import sys

from experiments.cli import main

sys.exit(main())
