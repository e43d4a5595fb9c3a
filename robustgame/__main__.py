"""``python -m robustgame``: the ``robustgame`` command line (the same as ``python -m robustgame.cli``)."""

import sys

from robustgame.cli import main

if __name__ == "__main__":
    sys.exit(main())
