"""What a site process is told (SiteConfig) and how it says it cannot go on (SiteFailure)."""

from dataclasses import dataclass
from pathlib import Path

from teleop.errors import RunFailure
from teleop.recording import RerunSink


class SiteFailure(RunFailure):
    """The run cannot go on (the other site or the proxy is gone, a queue overflowed); the message
    says which (the site's name is not in it: site_main and meta.json's outcome name the site)."""


@dataclass(frozen=True)
class SiteConfig:
    site: str                      # leader | follower
    scenario: Path
    overrides: tuple[str, ...]
    case: str | None
    scheme: str | None
    seed: int | None
    duration_s: float | None
    run_id: str
    connect: tuple[str, ...]
    listen: tuple[str, ...]
    clock: str
    direct: bool
    out: Path
    secure: Path | None = None     # certificate directory: TLS, own certificate, access rules (teleop certs)
    rerun: RerunSink = RerunSink()  # where the Rerun recording goes (teleop/recording/sink.py)
    rt_priority: int | None = None  # SCHED_FIFO priority (teleop/net/pacing.py); None: the normal scheduler
    record: str = "full"           # the record level (teleop/results/record.py): what the recording holds
    console_bind: str = "127.0.0.1"  # the leader: where the operator's console listens (teleop/operator/console.py)



