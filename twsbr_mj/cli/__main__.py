"""``python -m twsbr_mj.cli``: the ``twsbr`` command."""

import sys

from twsbr_mj.cli import main

sys.exit(main())
