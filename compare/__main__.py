"""``python -m compare`` is the ``lanebench`` command."""

import sys

from compare.cli import main

sys.exit(main())
