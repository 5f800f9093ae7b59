"""python -m netem: the netem proxy (see netem.proxy)."""

from netem.proxy import main
from teleop.errors import leave

if __name__ == "__main__":
    leave(main())
