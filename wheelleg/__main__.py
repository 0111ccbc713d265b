"""``python -m wheelleg``: the ``wheelleg`` command."""

import sys

from wheelleg.cli import main

sys.exit(main())
