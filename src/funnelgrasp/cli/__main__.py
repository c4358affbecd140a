"""``python -m funnelgrasp.cli``: the ``funnelgrasp`` command."""

import sys

from funnelgrasp.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
