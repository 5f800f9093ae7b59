"""DIR/link.json: how to reach a running launch's proxy, for `teleop netem ... --run DIR`.

`teleop launch` writes it (mode 0600) as soon as it has chosen the endpoint, into the run's
directory (while the run goes on, that is the launcher's staging directory next to DIR,
`.DIR.partial-*`; it becomes DIR at the end, so the paths inside are relative to the file):

    {"version": 1,
     "run_id": "run-1234-5678",                 the run's key namespace
     "endpoint": "tls/127.0.0.1:43123",         the proxy's (or, --direct, the leader's) endpoint
     "certs": "certs",                          the run's certificate directory, or null (--insecure)
     "identity": "operator"}                    whose certificate a client presents

The certificate directory holds the run's authority certificate and each process's pair (keys
0600, directory 0700); the authority's own key is deleted once they are issued, so nothing can
be added to the run later.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from teleop.errors import UserError
from teleop.net.keys import OPERATOR, check_name

FILE_NAME = "link.json"
VERSION = 1


class LinkFileError(UserError):
    """No readable link.json for the run directory given (the message says where it looked)."""


@dataclass(frozen=True)
class LinkInfo:
    run_id: str
    endpoint: str
    certs: Path | None        # absolute: resolved against the file's directory
    identity: str = OPERATOR


def write_link(run_dir: Path, run_id: str, endpoint: str, certs: str | None) -> Path:
    """Write run_dir/link.json (owner-only) atomically; certs relative to run_dir, or None."""
    path = Path(run_dir) / FILE_NAME
    tmp = path.with_name(f".{FILE_NAME}.tmp")
    data = {"version": VERSION, "run_id": check_name("run id", run_id), "endpoint": endpoint, "certs": certs,
            "identity": OPERATOR}
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)
    return path


def _candidates(run_dir: Path) -> list[Path]:
    """DIR/link.json, then those of the live staging directories of DIR (newest first)."""
    staged = sorted(run_dir.parent.glob(f".{run_dir.name}.partial-*/{FILE_NAME}"),
                    key=lambda p: p.stat().st_mtime, reverse=True)
    return [run_dir / FILE_NAME, *staged]


def read_link(run_dir: Path | str) -> LinkInfo:
    """The link of the run in run_dir (finished, or still running); LinkFileError if none is readable."""
    run_dir = Path(run_dir)
    for path in _candidates(run_dir):
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            continue
        except (OSError, ValueError) as exc:
            raise LinkFileError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
        if not isinstance(data, dict) or data.get("version") != VERSION:
            raise LinkFileError(f"{path}: not a version-{VERSION} link file")
        try:
            certs = data["certs"]
            return LinkInfo(check_name("run id", data["run_id"]), str(data["endpoint"]),
                            None if certs is None else (path.parent / certs).resolve(),
                            check_name("identity", data.get("identity", OPERATOR)))
        except (KeyError, TypeError, ValueError) as exc:
            raise LinkFileError(f"{path}: bad field ({exc})") from None
    raise LinkFileError(f"{run_dir}: no {FILE_NAME} (not a run directory of `teleop launch`, or the run has not "
                        "started yet)")
