"""``python -m omniform.cli``: the ``omniform`` command line."""

import sys

from . import main

sys.exit(main())
