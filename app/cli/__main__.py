"""``python -m app.cli``: the same as the ``matchanything`` command."""

import sys

from . import main

sys.exit(main())
