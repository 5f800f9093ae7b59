"""A fault injected into launched processes, as a bug would be: a sitecustomize on the children's
path (every Python imports it at start) through which the follower's exchange raises
ValueError("injected fault") from run time t_s on."""

import os
from pathlib import Path

SOURCE = """import sys
if "follower_site" in sys.orig_argv and all(any(m in a for a in sys.orig_argv) for m in {markers!r}):
    from teleop.site import sites

    step = sites.Follower.step

    def faulty(self, arrived, n_arrived, held, t0, *rest):
        if t0 >= {t_s!r}:
            raise ValueError("injected fault")
        return step(self, arrived, n_arrived, held, t0, *rest)

    sites.Follower.step = faulty
"""


def follower_fault(tmp: Path, t_s: float, markers: tuple[str, ...] = ()) -> str:
    """The fault written to tmp/inject/sitecustomize.py, for the follower of every run (or of the
    runs whose command line holds each of `markers`); the PYTHONPATH that puts it on the path."""
    inject = tmp / "inject"
    inject.mkdir()
    (inject / "sitecustomize.py").write_text(SOURCE.format(markers=tuple(markers), t_s=float(t_s)))
    return os.pathsep.join(filter(None, [str(inject), os.environ.get("PYTHONPATH")]))
