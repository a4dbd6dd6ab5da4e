"""``python -m groupplan`` is the ``groupplan`` command."""

import sys

from .cli import main

sys.exit(main())
