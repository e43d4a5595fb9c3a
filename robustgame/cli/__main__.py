"""``python -m robustgame.cli``: the ``robustgame`` command line."""

import sys

from robustgame.cli import main

sys.exit(main())
