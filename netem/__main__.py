"""python -m netem: the netem proxy (see netem.proxy)."""

import gc

if __name__ == "__main__":
    gc.disable()   # before the imports: teleop.errors.started
    from netem.proxy import main
    from teleop.errors import leave

    leave(main())
