"""``python -m lanebench`` is the ``lanebench`` command."""

import sys

from lanebench.compare.cli import main

sys.exit(main())
