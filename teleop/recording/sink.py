"""Where a process sends its recording: the `--rerun` flag (the same in every program), the
viewer probe and the fallbacks (connect to nothing or spawn without a display: save instead).

| value          | what                                                                      |
|----------------|---------------------------------------------------------------------------|
| `save`         | write OUT/recording.rrd (OUT: the program's output directory)             |
| `connect [URL]`| stream live to a running viewer (default rerun+http://127.0.0.1:9876/proxy); |
|                | if nothing listens there (a 0.2 s TCP probe), save instead, with a warning |
| `spawn`        | start a viewer and stream to it; without a display, save instead          |
| `off`          | nothing                                                                   |
"""

import argparse
import os
import socket
import sys
from dataclasses import dataclass
from urllib.parse import urlsplit

from teleop.errors import UserError

APP_ID = "teleop"
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
MODES = ("save", "connect", "spawn", "off")
FILE_NAME = "recording.rrd"
PROBE_TIMEOUT_S = 0.2       # a viewer on this machine or the LAN answers a TCP connect far sooner


@dataclass(frozen=True)
class RerunSink:
    """Where a process sends its recording: mode in MODES; url only for connect."""

    mode: str = "off"
    url: str = DEFAULT_URL

    def argv(self) -> list[str]:
        """The flag that asks a child process for this sink."""
        return ["--rerun", self.mode] + ([self.url] if self.mode == "connect" else [])

    def __str__(self) -> str:
        return " ".join(self.argv()[1:])


class _RerunAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        mode, rest = values[0], values[1:]
        if mode not in MODES:
            parser.error(f"{option_string}: {mode!r} is not one of {', '.join(MODES)}")
        if mode == "connect":
            if len(rest) > 1:
                parser.error(f"{option_string} connect takes one URL, got {' '.join(rest)}")
            url = rest[0] if rest else DEFAULT_URL
            try:
                _host_port(url)
            except ValueError as exc:
                parser.error(f"{option_string} connect: {exc}")
            setattr(namespace, self.dest, RerunSink("connect", url))
        elif rest:
            parser.error(f"{option_string} {mode} takes no argument, got {' '.join(rest)}")
        else:
            setattr(namespace, self.dest, RerunSink(mode))


def add_rerun_args(p: argparse.ArgumentParser, default: str = "off") -> None:
    """`--rerun save|connect [URL]|spawn|off` (parsed into a RerunSink, attribute `rerun`)."""
    p.add_argument("--rerun", nargs="+", action=_RerunAction, default=RerunSink(default),
                   metavar=("SINK", "URL"),
                   help=f"Rerun recording: save (OUT/{FILE_NAME}), connect [URL] (a running viewer, "
                        f"default {DEFAULT_URL}), spawn (a new viewer) or off; default {default}")


def _host_port(url: str) -> tuple[str, int]:
    parts = urlsplit(url)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname:
        raise UserError(f"{url!r} is not a viewer URL like {DEFAULT_URL}")
    return parts.hostname, parts.port or (443 if parts.scheme == "rerun+https" else 9876)


def viewer_listening(url: str, timeout_s: float = PROBE_TIMEOUT_S) -> bool:
    """Does anything accept a TCP connection at the viewer URL? (The SDK itself would retry an
    unreachable gRPC target for seconds; this answers in at most timeout_s.)"""
    try:
        with socket.create_connection(_host_port(url), timeout=timeout_s):
            return True
    except OSError:
        return False


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def warn(who: str, text: str) -> None:
    print(f"{who}: warning: {text}", file=sys.stderr, flush=True)


def resolve(sink: RerunSink, who: str, save_to: str | None) -> RerunSink:
    """The sink that will actually work: connect to nothing and spawn without a display become
    save (or off when there is nowhere to save: save_to None), with a warning."""
    instead = f"saving to {save_to} instead" if save_to else "not recording"
    if sink.mode == "connect" and not viewer_listening(sink.url):
        warn(who, f"no Rerun viewer at {sink.url}; {instead}")
        return RerunSink("save" if save_to else "off")
    if sink.mode == "spawn" and not has_display():
        warn(who, f"--rerun spawn needs a display (DISPLAY or WAYLAND_DISPLAY); {instead}")
        return RerunSink("save" if save_to else "off")
    if sink.mode == "save" and not save_to:
        raise UserError("--rerun save needs an output directory")
    return sink


def for_children(sink: RerunSink, who: str = "launch") -> RerunSink:
    """What `teleop launch` asks of its processes: a connect probed once here (save if nothing
    listens), a spawn done once here (one viewer for all three, which they then connect to)."""
    sink = resolve(sink, who, f"each process's {FILE_NAME}")
    if sink.mode != "spawn":
        return sink
    import rerun as rr

    port = 9876
    try:
        rr.RecordingStream(APP_ID).spawn(port=port, connect=False)
    except Exception as exc:  # the viewer binary failed to start
        warn(who, f"could not start a Rerun viewer ({exc}); saving each process's {FILE_NAME} instead")
        return RerunSink("save")
    return RerunSink("connect", f"rerun+http://127.0.0.1:{port}/proxy")
