"""``python -m phasefilter.cli``: the command line."""

import sys

from phasefilter.cli import main

sys.exit(main())
