"""The proxy's control plane as a client speaks it (`teleop netem get|set`), and profile files.

The proxy serves the plane (netem/proxy.py, `Proxy.control`): a query on the run's control key
carrying {"op": "get"} or {"op": "set", "direction": "d1"|"d2"|"both", "profile": SPEC} is
answered with {"ok": True, "run_id", "clock", "directions": {name: {...}}, "rejected"} or
{"ok": False, "error": WHY}. A client finds the run (`find_run`), builds one request
(`get_request`, `set_request`), sends it (`ask`) and reads the answer (`direction_lines`). A
profile .toml file becomes the inline SPEC the proxy takes (`link_profile`). The errors name
`teleop netem`'s options: it is the one program that speaks this plane.
"""

from dataclasses import dataclass
from pathlib import Path

from teleop.config.scenario import ScenarioError, read_toml
from teleop.errors import RunFailure
from teleop.net import security, transport, wire
from teleop.net.keys import OPERATOR, Keys
from teleop.net.linkfile import read_link

# How long a client waits for the router (TLS handshake included) and then for the proxy's
# answer [s]: on a loaded host either can take several seconds. An unreachable router is reported
# after this long.
OPERATOR_WAIT_S = 10.0


class NetemError(RunFailure):
    """The proxy did not answer, or refused the request (the running profile stays in force)."""


@dataclass(frozen=True)
class Target:
    """One run's proxy and the credentials to reach it."""

    keys: Keys                 # the run's key expressions (its id checked)
    connect: list[str]         # the proxy's endpoints; empty: transport.DEFAULT_ENDPOINT
    secure: Path | None        # certificate directory (TLS), or None
    insecure: bool             # plain tcp, chosen with --insecure or by a launch's link.json

    @property
    def endpoints(self) -> list[str]:
        return self.connect or [transport.DEFAULT_ENDPOINT]


def find_run(run: Path | None, run_id: str | None, connect: list[str], secure: Path | None,
             insecure: bool) -> Target:
    """The run to speak to: what the options say, completed from a local launch's `run`/link.json
    (its run id, endpoint and certificates) where they leave it open."""
    if run is not None:
        info = read_link(run)
        run_id = run_id or info.run_id
        connect = connect or [info.endpoint]
        if secure is None and not insecure:
            secure, insecure = info.certs, info.certs is None
    if not run_id:
        raise ScenarioError("which run? --run DIR (a launch's output directory) or --run-id ID --connect ENDPOINT")
    return Target(Keys(run_id), connect, secure, insecure)


def get_request() -> dict:
    """The request for the running profiles, counts and epochs."""
    return {"op": "get"}


def set_request(direction: str, profile: str) -> dict:
    """The request for a new profile of `direction` (d1, d2 or both): `profile` an inline spec or
    a .toml profile file (`link_profile`)."""
    if not profile:
        raise ScenarioError("netem set needs a PROFILE: an inline spec (constant:0.2;loss=bernoulli:p=0.05) or a .toml file")
    return {"op": "set", "direction": direction, "profile": link_profile(profile)}


def ask(target: Target, identity: str, request: dict) -> dict:
    """Send `request` to the target's proxy, presenting `identity`'s certificate on a secured link;
    the proxy's accepting answer (NetemError when none comes within OPERATOR_WAIT_S or it refuses)."""
    if target.secure is None and not target.insecure:
        raise ScenarioError("no credentials: --run DIR (a launch's own), --secure CERTDIR, or --insecure for a "
                            "proxy on plain tcp")
    tls = security.secured(target.secure, identity)
    conf = transport.make_config("client", target.endpoints, (), connect_timeout_ms=int(OPERATOR_WAIT_S * 1000),
                                 tls=tls)
    with transport.Link(conf) as link:
        replies = link.query(target.keys.control, wire.encode_obj(request), timeout_s=OPERATOR_WAIT_S)
    if not replies:
        raise NetemError(f"no proxy answered for run '{target.keys.run_id}' at {', '.join(target.endpoints)}"
                         + (f" (a secured proxy answers the {OPERATOR} identity only; this is "
                            f"'{identity}')" if tls and identity != OPERATOR else ""))
    reply = wire.decode_obj(replies[0])
    if not reply.get("ok"):
        raise NetemError(f"refused: {reply.get('error')}")
    return reply


def direction_lines(reply: dict) -> list[str]:
    """A line per direction of an accepting answer: its profile, impairments, epoch, bound and counts."""
    lines = []
    for name, d in reply["directions"].items():
        extra = f"; {d['impairments']}" if d.get("impairments") else ""
        lines.append(f"{name}: {d['profile']}{extra} (epoch {d['epoch']}, bound {d['bound_s']:g} s; sent {d['sent']}, "
                     f"delivered {d['delivered']}, dropped {d['dropped']})")
    return lines


def link_profile(profile: str) -> str:
    """PROFILE as the proxy takes it: an inline spec as it is, or a TOML profile file turned into one
    (keys delay, loss, dropouts; the proxy validates the result against its bounds)."""
    path = Path(profile)
    if not profile.endswith(".toml"):
        return profile
    data = read_toml(path, "profile file")
    unknown = set(data) - {"delay", "loss", "dropouts", "impairments", "about"}
    if unknown:
        raise ScenarioError(f"profile file {path}: unknown key '{sorted(unknown)[0]}' (delay, loss, dropouts, impairments, about)")
    parts = []
    for key in ("delay", "loss", "impairments"):
        if key in data:
            if not isinstance(data[key], str):
                raise ScenarioError(f"profile file {path}: {key} must be a string, e.g. constant:0.2")
            parts.append(f"loss={data[key]}" if key == "loss" else data[key])
    for i, item in enumerate(data.get("dropouts", [])):
        if (not isinstance(item, list) or len(item) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in item)):
            raise ScenarioError(f"profile file {path}: dropouts[{i}] must be [start_s, duration_s]")
        parts.append(f"dropout={item[0]}:{item[1]}")
    if not parts:
        raise ScenarioError(f"profile file {path}: sets nothing (delay, loss, dropouts, impairments)")
    return ";".join(parts)
