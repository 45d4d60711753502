"""``python -m tiltdem ...`` is the same as the ``tiltdem`` command."""

import sys

from .cli import main

sys.exit(main())
