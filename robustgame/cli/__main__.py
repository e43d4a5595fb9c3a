"""``python -m robustgame.cli``: the ``robustgame`` command line."""

import sys

from robustgame.cli import main

# guarded, so that importing the module (the API docs' autosummary does) does not run the command line
if __name__ == "__main__":
    sys.exit(main())
