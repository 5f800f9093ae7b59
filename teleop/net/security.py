"""What secures a run: the TLS files of each identity, the router's access rules, TLS endpoints.

TLS on every link, each process presenting its own certificate (mutual TLS) issued by the run's
local authority (teleop/net/certs.py), the subject common name being the identity; the router
admits only that authority's certificates and applies `access_control(keys, hub)` by common name.
The ACL cannot be changed while a router runs. (No Zenoh here: teleop/net/transport.py turns
these into a session's configuration.)
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from teleop.errors import UserError
from teleop.net.keys import OPERATOR, SITES, Keys, check_name


@dataclass(frozen=True)
class TlsFiles:
    """The TLS files of one identity in a certificate directory (the layout `teleop certs` writes):
    `ca` the authority every process trusts, `cert` and `key` the identity's own (PEM)."""

    CA = "ca.pem"
    CA_KEY = "ca-key.pem"  # read by `teleop certs` only; never mounted into a process

    identity: str
    ca: Path
    cert: Path
    key: Path

    @classmethod
    def in_dir(cls, certdir: Path | str, identity: str) -> TlsFiles:
        """The files of `identity` in `certdir`: ca.pem, IDENTITY.pem, IDENTITY-key.pem."""
        d = Path(certdir)
        check_name("identity", identity)
        return cls(identity, d / cls.CA, d / f"{identity}.pem", d / f"{identity}-key.pem")

    def check(self) -> TlsFiles:
        """Self, or UserError naming the files that are missing."""
        missing = [str(p) for p in (self.ca, self.cert, self.key) if not p.is_file()]
        if missing:
            raise UserError(f"--secure: missing {', '.join(missing)} (create them with `teleop certs "
                             f"{self.ca.parent}`)")
        for p in (self.ca, self.cert, self.key):
            try:
                with open(p, "rb"):
                    pass
            except OSError as exc:
                raise UserError(f"--secure: cannot read {p} ({exc.strerror})") from None
        return self


# Plausibility of a state sample, judged by every receiver (the sites, and the proxy before it
# schedules one; docs/security.md): its time may lead the receiver's own clock by at most
# CLOCK_SKEW_NS in real time (the processes agree the start by wall clock, so only the hosts'
# clock difference can put a genuine sample ahead), and by at most the longest delay bound T plus
# two periods in lockstep (a site waits for the other's samples, so it runs ahead only by what the
# delay lets it see in advance). Later ones are rejected as `future`.
CLOCK_SKEW_NS = 20_000_000
# Real-time flood limits, per inbound key (each has one legitimate sender): samples admitted per
# exchange period on average (a genuine sender sends one), in bursts of up to INBOUND_BURST (the
# backlog a frozen proxy releases at once); status reports per second.
RATE_PER_PERIOD = 4
INBOUND_BURST = 8192
STATUS_RATE_HZ = 200.0


def secured(certdir: Path | str | None, identity: str) -> TlsFiles | None:
    """The checked TLS files of `identity` in `certdir` (ValueError naming what is missing), or
    None if `certdir` is None (not secured)."""
    return None if certdir is None else TlsFiles.in_dir(certdir, identity).check()


def secure_endpoint(endpoint: str) -> str:
    """`endpoint` on TLS: tcp/HOST:PORT becomes tls/HOST:PORT, tls/ stays; anything else is a
    UserError (one option secures a process, so its tcp endpoints follow it)."""
    proto, sep, address = endpoint.partition("/")
    if not sep or proto not in ("tcp", "tls"):
        raise UserError(f"endpoint {endpoint!r}: a secured link is tls/HOST:PORT (or tcp/HOST:PORT, made tls)")
    return f"tls/{address}"


def access_control(keys: Keys, hub: str = "netem") -> dict:
    """The router's access rules for one run, by certificate common name (default: deny).

    hub: the identity that runs the router ("netem", or "leader" in direct mode). The router's own
    session is local and not filtered; these rules apply to what its clients send (ingress) and
    receive (egress):
    - a site publishes only its own raw state and status keys, and receives only its inbound
      states (the proxy's delivered key; the other site's raw key in direct mode), the other
      site's status (the start announcement) and the proxy's (its acknowledgement of a site's
      last messages); it sees every run process's liveliness;
    - only the hub publishes on the delivered keys (nobody else is allowed to put there);
    - only the operator queries the proxy's control key (get and set alike: a rule cannot see
      inside a query, and no site needs the control plane), and receives its replies;
    - anyone else (a certificate of the authority with another name) is denied everything.
    """
    if hub not in ("netem", *SITES):
        raise ValueError(f"hub {hub!r} is not netem, leader or follower")
    rules: list[dict] = []
    policies: list[dict] = []

    def allow(identity: str, flow: str, messages: list[str], key_exprs: list[str]) -> None:
        rule_id = f"{identity}-{flow}-{len(rules)}"
        rules.append({"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
                      "key_exprs": key_exprs})
        policies[-1]["rules"].append(rule_id)

    for site in SITES:
        if site == hub:
            continue
        other = SITES[1 - SITES.index(site)]
        inbound = keys.delivered(site) if hub == "netem" else keys.raw(other)
        policies.append({"id": f"{site}-policy", "subjects": [site], "rules": []})
        allow(site, "ingress", ["put"], [keys.raw(site), keys.status(site)])
        # The proxy's status key: its acknowledgement that it heard all a site sent (netem/proxy.py).
        heard = [keys.status(other)] + ([keys.status("netem")] if hub == "netem" else [])
        allow(site, "ingress", ["declare_subscriber"], [inbound, *heard])
        allow(site, "egress", ["put"], [inbound, *heard])
        # Declarations of the subscribers to what the site publishes (its publishers' matching status).
        allow(site, "egress", ["declare_subscriber"], [keys.raw(site), keys.status(site)])
        allow(site, "ingress", ["liveliness_token"], [keys.alive(site)])
        allow(site, "ingress", ["declare_liveliness_subscriber", "liveliness_query"], [keys.alive_any])
        allow(site, "egress", ["liveliness_token"], [keys.alive_any])
    policies.append({"id": f"{OPERATOR}-policy", "subjects": [OPERATOR], "rules": []})
    allow(OPERATOR, "ingress", ["query"], [keys.control])
    allow(OPERATOR, "egress", ["reply", "declare_queryable"], [keys.control])
    subjects = [{"id": name, "cert_common_names": [name]} for name in (*SITES, OPERATOR) if name != hub]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def add_security_args(p, whose: str) -> None:
    """--secure CERTDIR or --insecure, one of them required: a process never runs unauthenticated
    by accident."""
    group = p.add_mutually_exclusive_group(required=True)
    group.add_argument("--secure", type=Path, metavar="CERTDIR",
                       help=f"mutual TLS with {whose} certificate from CERTDIR (teleop certs); endpoints become tls/")
    group.add_argument("--insecure", action="store_true", help="plain tcp, no authentication (warned about)")


def warn_if_insecure(who: str, insecure: bool) -> None:
    if insecure:
        print(f"{who}: warning: --insecure: plain tcp without authentication", file=sys.stderr, flush=True)
