"""``python -m phasefilter``: the command line (see :mod:`phasefilter.cli`)."""

import sys

from phasefilter.cli import main

sys.exit(main())
