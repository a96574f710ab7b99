"""``python -m transplant.cli <stage>``: the ``transplant`` command."""

import sys

from .commands import main

sys.exit(main())
