"""One participant through a trial's conditions, in their counterbalanced order, a row each.

    DIR/trial.json             what the trial is: a later call into DIR must be the same trial
    DIR/ID/<condition>/        each condition's run directory (<condition>.failed: a failed run's outputs)
    DIR/trials.parquet         a row per participant and condition (teleop.trials.table)

A run is the caller's `run(condition, run_dir) -> metrics` (a `teleop launch`: teleop/apps/trial.py),
which writes run_dir whole or not at all and raises RunFailure for a run that failed (a process,
the proxy or the link gone): that condition is a row with its error, and the trial goes on.
Before each run of a person's trial a ready screen (teleop.trials.ready: the participant's page
and the experimenter's terminal) names the condition and waits for them.

Resuming: a condition with a row is done; one whose run directory is complete without a row (the
trial was killed between the two) gets its row from that directory; the others run.
"""

import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Protocol

from teleop.errors import RunFailure, UserError
from teleop.results.outputs import OutputError, failed_path, write_text_atomic
from teleop.trials import order, table
from teleop.trials.spec import Condition, Trial

DESCRIPTION = "trial.json"
SHOWN = ("name", "metrics")   # what of trial.json only the figure shows: a trial file may change them
Run = Callable[[Condition, Path], dict]


def open_dir(out: Path, trial: Trial) -> None:
    """DIR made a trial directory of this trial, or checked to be one already (its name and
    metrics, which only the figure shows, taken from the trial file)."""
    text = json.dumps(trial.describe(), indent=2) + "\n"
    desc = out / DESCRIPTION
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a directory")
    if desc.is_file():
        old, new = json.loads(desc.read_text()), json.loads(text)
        differ = [k for k in sorted(old.keys() | new.keys()) if k not in SHOWN and old.get(k) != new.get(k)]
        if differ:
            raise OutputError(f"--out {out}: holds another trial (its {', '.join(differ)} in {desc} differ from "
                              f"{trial.source}'s; use a new --out)")
        if old != new:
            write_text_atomic(desc, text)
        return
    if out.is_dir() and any(out.iterdir()):
        raise OutputError(f"--out {out}: directory exists, is not empty and holds no trial ({DESCRIPTION})")
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(desc, text)


def described(out: Path) -> dict:
    """DIR/trial.json of a trial directory."""
    try:
        return json.loads((out / DESCRIPTION).read_text())
    except FileNotFoundError:
        raise OutputError(f"{out}: not a trial directory ({DESCRIPTION} not found)") from None


def say(text: str) -> None:
    print(f"trial: {text}", file=sys.stderr, flush=True)


def check_index(rows: list[dict], participant: str, index: int, out: Path) -> None:
    """One index per participant and one participant per index, across calls."""
    for r in rows:
        if r["participant"] == participant and r["index"] != index:
            raise UserError(f"--participant {participant}: has index {r['index']} in {out / table.TABLE}, not {index}")
        if r["participant"] != participant and r["index"] == index:
            raise UserError(f"--index {index}: participant {r['participant']} has it in {out / table.TABLE}")


class Screen(Protocol):
    """The ready screen of a person's trial (teleop.trials.ready: the participant's page and the
    experimenter's terminal). position: in the participant's order, 0 first."""

    def ready(self, condition: Condition, position: int, total: int, run_dir: Path) -> bool:
        """Wait until the participant is ready for the condition (True) or the trial stops here (False)."""

    def ended(self, condition: Condition, position: int, error: str | None) -> None:
        """Its run is over: completed (None) or failed (why)."""

    def finished(self, stopped: bool) -> None:
        """The participant's conditions are done, or stopped before one."""


def run_participant(trial: Trial, participant: str, index: int, out: Path, run: Run,
                    screen: Screen | None = None) -> int:
    """The participant's conditions that have no row yet, in their order, a row each (the screen
    before each run; None: each starts at once); how many ran."""
    ordered = trial.order(index)
    done = {r["condition"] for r in table.read(out) if r["participant"] == participant}
    size = order.size(len(ordered))
    if trial.count % size:
        say(f"warning: {trial.count} participants planned ([trial] participants) for {len(ordered)} conditions: "
            f"the order is balanced over a multiple of {size}")
    say(f"{participant} (index {index}): " + ", ".join(c.name + (" (done)" if c.name in done else "") for c in ordered))
    ran, stopped = 0, False
    for position, condition in enumerate(ordered):
        if condition.name in done:
            continue
        run_dir = out / participant / condition.name
        base = {"participant": participant, "index": index, "position": position, "condition": condition.name,
                "profile": condition.profile, "scheme": condition.scheme, "course": condition.course,
                "case": condition.spec.case}
        if (run_dir / "metrics.json").is_file():   # it ran, and the trial was killed before its row
            table.append(out, completed(base, json.loads((run_dir / "metrics.json").read_text()), run_dir, out, None))
            continue
        if screen is not None and not screen.ready(condition, position, len(ordered), run_dir):
            say(f"stopped before {condition.name}")
            stopped = True
            break
        say(f"{participant}: condition {position + 1} of {len(ordered)}, {condition.name}")
        started = datetime.now(timezone.utc).isoformat(timespec="seconds")
        t0 = time.perf_counter()
        try:
            row = completed(base, run(condition, run_dir), run_dir, out, started)
        except RunFailure as exc:
            kept = failed_path(run_dir)
            row = {**base, "outcome": f"failed: {exc}", "error": str(exc), "started": started,
                   "wall_s": time.perf_counter() - t0, "run_dir": str(kept.relative_to(out)) if kept.exists() else None}
            say(f"{condition.name} failed: {exc}; going on")
        table.append(out, row)
        ran += 1
        if screen is not None:
            screen.ended(condition, position, row["error"])
    if screen is not None:
        screen.finished(stopped)
    return ran


def completed(base: dict, metrics: dict, run_dir: Path, out: Path, started: str | None) -> dict:
    """The row of a completed run (started: its start, None where it is not known)."""
    return {**base, "outcome": "completed", "error": None, "run_dir": str(run_dir.relative_to(out)),
            "started": started, "wall_s": metrics.get("wall_s"), **table.figures(metrics)}
