"""Run directories written whole or not at all.

Everything of a run is written into a hidden sibling directory, which is renamed to the requested
one only when complete: an interrupted or failed run leaves no half-written output. An existing,
non-empty output directory is never overwritten unless asked (`--force`).
"""

import json
import os
import shutil
import tempfile
import zipfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from teleop.errors import UserError


class OutputError(UserError):
    pass


def check_target(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise OutputError(f"--out {out}: directory exists and is not empty (use --force to replace it)")
    # Can the run's staging directory be made beside it? Tried in the nearest existing ancestor
    # (and removed at once): permissions alone do not say (root may not write /proc either).
    ancestor = out.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    try:
        os.rmdir(tempfile.mkdtemp(prefix=f".{out.name}.probe-", dir=ancestor))
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot be created in {ancestor} ({exc.strerror})") from None


def failed_path(out: Path) -> Path:
    """Where a failed run's outputs are kept when `staged` is asked to keep them."""
    return out.with_name(out.name + ".failed")


def _stage_prefix(out: Path) -> str:
    return f".{out.name}.partial-"


def staging(out: Path) -> list[Path]:
    """The staging directories of `out` now (a run of it under way: staged's)."""
    return sorted(out.parent.glob(_stage_prefix(out) + "*"))


@contextmanager
def staged(out: Path, force: bool = False, keep_on: tuple[type[BaseException], ...] = ()):
    """Yield a staging directory that becomes `out` when the block completes without error.

    An exception of a type in keep_on moves the staging directory to failed_path(out) (replacing
    an older one), so that what the run left can be read; any other removes it."""
    check_target(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=_stage_prefix(out), dir=out.parent))
    try:
        yield stage
    except keep_on:
        kept = failed_path(out)
        shutil.rmtree(kept, ignore_errors=True)
        os.replace(stage, kept)
        raise
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    os.replace(stage, out)


def write_json(path: Path, data) -> None:
    path.write_text(json.dumps(data, indent=2, sort_keys=False, allow_nan=False) + "\n")


def write_npz(path: Path, arrays: dict[str, np.ndarray], compress: bool = False) -> None:
    """np.savez's file (np.load reads it); compress: deflated at level 1 (a trajectory to ~60 %,
    ~1.2 s for a 100 s run; zlib releases the GIL, so it can run beside other work), each array
    column-major (a signal's components one after the other: 0.66 MB less of a 100 s lockstep
    run's 39.3 MB, in the same time; np.load gives the same values)."""
    if not compress:
        np.savez(path, **arrays)
        return
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, array in arrays.items():
            a = np.asanyarray(array)
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asfortranarray(a) if a.ndim > 1 else a, allow_pickle=False)


def write_text_atomic(path: Path, text: str) -> None:
    """Replace a file's text whole: written beside it, then renamed over it."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
