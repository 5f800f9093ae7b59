"""python -m netem: the netem proxy (see netem.proxy)."""

import sys

from netem.proxy import main

if __name__ == "__main__":
    sys.exit(main())
