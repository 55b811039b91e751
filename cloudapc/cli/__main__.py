"""``python -m cloudapc.cli``: the same as ``cloudapc-market``."""

import sys

from cloudapc.cli import main

if __name__ == "__main__":
    sys.exit(main())
