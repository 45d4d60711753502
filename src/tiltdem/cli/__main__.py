"""``python -m tiltdem.cli ...`` is the same as the ``tiltdem`` command."""

import sys

from . import main

sys.exit(main())
