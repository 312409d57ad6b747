"""``python -m lambda_exu``: the console script."""

import sys

from .cli import main

sys.exit(main())
