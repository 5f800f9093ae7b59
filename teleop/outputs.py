"""Run directories written whole or not at all.

Everything of a run is written into a hidden sibling directory, which is renamed to the requested
one only when complete: an interrupted or failed run leaves no half-written output. An existing,
non-empty output directory is never overwritten unless asked (`--force`).
"""

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np


class OutputError(ValueError):
    pass


def check_target(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise OutputError(f"--out {out}: directory exists and is not empty (use --force to replace it)")


@contextmanager
def staged(out: Path, force: bool = False):
    """Yield a staging directory that becomes `out` when the block completes without error."""
    check_target(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    os.replace(stage, out)


def write_json(path: Path, data) -> None:
    path.write_text(json.dumps(data, indent=2, sort_keys=False, allow_nan=False) + "\n")


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    np.savez(path, **arrays)
