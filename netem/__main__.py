"""python -m netem: the netem proxy (netem/serve.py runs it; netem/proxy.py is what it does)."""

import gc

if __name__ == "__main__":
    gc.disable()   # before the imports: teleop.errors.started
    from netem.serve import main
    from teleop.errors import leave

    leave(main())
