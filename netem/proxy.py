"""The netem proxy: the hub every state crosses, imposing per-direction delay, loss and dropouts.

It is the Zenoh router (the sites are its clients), subscribes to both sites' raw state keys,
and republishes each message on the other site's inbound key:
- lockstep: at once, stamped with its release time (a lost message becomes a drop notice, so
  the receiver's virtual time still advances);
- realtime: held until its release (send wall time + imposed delay), then forwarded; a lost
  message is not forwarded.
Release times come from netem.channel.release_ns (FIFO: never earlier than the previous release
of that direction), so a profile change applies to later messages only and never releases queued
ones early. Every message is logged to DIR/messages.csv (a restarted proxy: messages.1.csv, ...).

Runtime control: a queryable on the run's control key answers {"op": "get"} and
{"op": "set", "direction": "d1"|"d2"|"both", "profile": SPEC}; an invalid profile is refused with
its validation error and the running one stays in force.
"""

import argparse
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from netem.channel import release_ns
from netem.loss import STREAMS, LossModel, is_lost, parse_link
from netem.profiles import DelayProfile, ProfileError
from teleop import pacing, recording, scenario, system, transport, wire

LOG_COLUMNS = ("direction", "seq", "send_t_ns", "send_wall_ns", "recv_wall_ns", "release_ns", "release_wall_ns",
               "forward_wall_ns", "dropped", "epoch")

# Raw key of the sender -> (direction, receiving site).
ROUTES = {"leader": ("d2", "follower"), "follower": ("d1", "leader")}


@dataclass
class Direction:
    name: str
    profile: DelayProfile
    loss: LossModel
    seed: int
    bound_s: float
    epoch: int = 0
    prev_release_ns: int = -1

    def __post_init__(self):
        self.chain = np.zeros(1, np.int64)   # the Gilbert–Elliott state: continuous across changes
        self._versions: deque = deque()       # (in force from [wall ns], epoch, delay kernel, loss kernel)
        self.set(self.profile, self.loss, since_wall_ns=0)

    def set(self, profile: DelayProfile, loss: LossModel, since_wall_ns: int) -> None:
        """Apply profile and loss to the messages that arrive from since_wall_ns on (time.time_ns());
        the first set is epoch 0, each later one the next epoch."""
        if self._versions:
            self.epoch += 1
        self.profile, self.loss = profile, loss
        self._versions.append((since_wall_ns, self.epoch, profile.compiled(), loss.compiled()))

    def warm_up(self) -> None:
        """Load (or compile) the kernels before the sites can reach us: a first message must not
        wait for a compiler (that held real-time messages ~0.3 s once)."""
        _, _, (code, params, kt, kd), (lcode, lparams, windows) = self._versions[-1]
        release_ns(0, code, params, kt, kd, -1)
        is_lost(lcode, lparams, self.seed, STREAMS[self.name], 0, 0.0, windows, np.zeros(1, np.int64))

    def schedule(self, seq: int, send_ns: int, arrived_wall_ns: int) -> tuple[int, bool, int]:
        """(release time, lost, epoch) of message seq sent at send_ns, under the profile in force
        when it arrived; called in arrival order (which the proxy may process later, in batches)."""
        versions = self._versions
        while len(versions) > 1 and versions[1][0] <= arrived_wall_ns:
            versions.popleft()   # arrivals come in order: no later one needs it
        _, epoch, (code, params, kt, kd), (lcode, lparams, windows) = versions[0]
        self.prev_release_ns = int(release_ns(send_ns, code, params, kt, kd, self.prev_release_ns))
        lost = bool(is_lost(lcode, lparams, self.seed, STREAMS[self.name], seq, send_ns * 1e-9, windows, self.chain))
        return self.prev_release_ns, lost, epoch


class Proxy:
    def __init__(self, rs: system.RunSpec, run_id: str, clock: str, out: Path):
        link = system.link(rs)
        T1, T2 = rs.bounds
        self.rs, self.run_id, self.clock = rs, run_id, clock
        self.mu = rs.scenario.delay.mu
        self.dirs = {d: Direction(d, link.delay(d), link.loss(d), link.seed, T)
                     for d, T in (("d1", T1), ("d2", T2))}
        for d in self.dirs.values():
            d.warm_up()
        self.lock = threading.Lock()
        self.rejects = {s: wire.RejectCounter(run_id=run_id, sender=s) for s in ROUTES}
        self.counts = {d: {"sent": 0, "delivered": 0, "dropped": 0} for d in self.dirs}
        self.queues: dict[str, deque] = {d: deque() for d in self.dirs}
        out.mkdir(parents=True, exist_ok=True)
        # A proxy restarted into the same directory (the launcher's or Compose's restart) keeps
        # its predecessor's log: messages.csv, then messages.1.csv, ...
        log_path = next(p for k in range(1000) if not (p := out / ("messages.csv" if k == 0 else f"messages.{k}.csv")).exists())
        self.log_fh = open(log_path, "x", newline="", buffering=1 << 16)
        self.log_fh.write(",".join(LOG_COLUMNS) + "\n")  # CSV: numbers and direction names, nothing to quote
        self.last_sim_t = 0.0
        self.rerun: recording.NetemLog | None = None

    # Control plane (runs on a Zenoh thread).
    def control(self, request: bytes) -> bytes:
        try:
            req = wire.decode_obj(request)
        except wire.WireError as exc:
            return wire.encode_obj({"ok": False, "error": f"bad request: {exc}"})
        if req.get("op") == "get":
            return wire.encode_obj({"ok": True, **self.describe()})
        if req.get("op") != "set":
            return wire.encode_obj({"ok": False, "error": f"unknown op {req.get('op')!r} (get, set)"})
        which = req.get("direction")
        if which not in ("d1", "d2", "both"):
            return wire.encode_obj({"ok": False, "error": f"direction must be d1, d2 or both, got {which!r}"})
        spec = req.get("profile")
        if not isinstance(spec, str):
            return wire.encode_obj({"ok": False, "error": "profile must be an inline spec string"})
        names = ["d1", "d2"] if which == "both" else [which]
        try:
            new = {}
            for name in names:
                prof, loss = parse_link(spec, name, self.rs.duration_s)
                if prof is not None:
                    prof.validate(name, self.dirs[name].bound_s, self.mu, self.rs.duration_s)
                new[name] = (prof, loss)
        except ProfileError as exc:
            return wire.encode_obj({"ok": False, "error": str(exc)})
        with self.lock:
            for name, (prof, loss) in new.items():
                d = self.dirs[name]
                d.set(prof or d.profile, loss or d.loss, time.time_ns())
                if self.rerun is not None:
                    self.rerun.event(f"{name}: profile {d.profile.spec}, loss {d.loss.describe()} (epoch {d.epoch})")
        return wire.encode_obj({"ok": True, **self.describe()})

    def describe(self) -> dict:
        with self.lock:
            return {"run_id": self.run_id, "clock": self.clock,
                    "directions": {d.name: {"profile": d.profile.spec, "loss": d.loss.describe(), "epoch": d.epoch, "bound_s": d.bound_s,
                                            **self.counts[d.name]} for d in self.dirs.values()},
                    "rejected": {s: r.rejected for s, r in self.rejects.items()}}

    def on_message(self, sender: str, item: transport.Received, outlets) -> None:
        msg = self.rejects[sender].try_decode(item.payload)
        if msg is None or msg.release_ns is not None or msg.dropped:
            return
        direction, _ = ROUTES[sender]
        with self.lock:
            d = self.dirs[direction]
            rel, lost, epoch = d.schedule(msg.seq, msg.t_ns, item.recv_wall_ns)
        counts = self.counts[direction]
        counts["sent"] += 1
        release_wall = msg.wall_ns + (rel - msg.t_ns)
        if lost:
            counts["dropped"] += 1
            if self.clock == "lockstep":  # an empty notice, so the receiver's virtual time advances
                outlets[direction].put(wire.encode(wire.StateMessage(
                    msg.run_id, msg.sender, msg.seq, msg.t_ns, msg.wall_ns, (0.0, 0.0), (0.0, 0.0), release_ns=rel,
                    epoch=epoch, dropped=True)))
            self._log(direction, msg, item.recv_wall_ns, rel, release_wall, None, True, epoch)
        elif self.clock == "lockstep":
            self._forward(outlets[direction], msg, rel, epoch)
            counts["delivered"] += 1
            self._log(direction, msg, item.recv_wall_ns, rel, release_wall, time.time_ns(), False, epoch)
        else:
            self.queues[direction].append((release_wall, msg, item.recv_wall_ns, rel, epoch))

    @staticmethod
    def _forward(outlet, msg: wire.StateMessage, rel: int, epoch: int) -> None:
        (p0, p1), (v0, v1) = msg.pos, msg.vel
        outlet.put(wire.encode_state(msg.run_id, msg.sender, msg.seq, msg.t_ns, msg.wall_ns, p0, p1, v0, v1, rel, epoch))

    def release_due(self, outlets) -> int | None:
        """Forward every held message whose release wall time has come; the next one's time, if any."""
        nxt = None
        for direction, q in self.queues.items():
            if q and q[0][0] <= time.time_ns():
                outlet, counts = outlets[direction], self.counts[direction]
                while q and q[0][0] <= time.time_ns():
                    release_wall, msg, recv_wall, rel, epoch = q.popleft()
                    self._forward(outlet, msg, rel, epoch)
                    counts["delivered"] += 1
                    self._log(direction, msg, recv_wall, rel, release_wall, time.time_ns(), False, epoch)
            if q and (nxt is None or q[0][0] < nxt):
                nxt = q[0][0]
        return nxt

    def _log(self, direction, msg, recv_wall, rel, release_wall, forward_wall, dropped, epoch):
        self.log_fh.write(f"{direction},{msg.seq},{msg.t_ns},{msg.wall_ns},{recv_wall},{rel},{release_wall},"
                          f"{'' if forward_wall is None else forward_wall},{int(dropped)},{epoch}\n")
        if self.rerun is not None:
            self.rerun.message(direction, msg.t_ns, msg.wall_ns, rel, forward_wall, dropped)

    def close(self):
        self.log_fh.close()


def run(rs: system.RunSpec, run_id: str, clock: str, listen: tuple[str, ...], out: Path,
        secure: Path | None = None, rerun: recording.RerunSink = recording.RerunSink()) -> int:
    proxy = Proxy(rs, run_id, clock, out)
    rec = recording.open_recording(rerun, run_id, out, "netem")
    proxy.rerun = recording.NetemLog(rec, clock == "realtime") if rec else None
    keys = transport.keys(run_id)
    tls = transport.secured(secure, "netem")  # the router: TLS, and the run's access rules
    conf = transport.make_config("router", (), listen, tls=tls, access=transport.access_control(keys) if tls else None)
    seen: set[str] = set()
    try:
        with transport.Link(conf) as link:
            inbox = link.subscribe(keys.raw("leader"), maxlen=65536)
            link.subscribe(keys.raw("follower"), inbox=inbox)
            # Real time: a site cut off must not stall the proxy (and so the other site): drop.
            block = clock == "lockstep"
            outlets = {"d2": link.publisher(keys.delivered("follower"), block),
                       "d1": link.publisher(keys.delivered("leader"), block)}
            link.serve(keys.control, proxy.control)
            presence = link.watch_alive(keys.alive_any)
            link.declare_alive(keys.alive("netem"))
            sender_of = {keys.raw("leader"): "leader", keys.raw("follower"): "follower"}
            while True:
                wait_s = 0.05
                if clock == "realtime":
                    nxt = proxy.release_due(outlets)
                    wait_s = 0.05 if nxt is None else max(0.0, min(0.05, (nxt - time.time_ns()) * 1e-9))
                    if all(proxy.queues.values()):
                        # Both directions hold a message: an arrival now is released after those
                        # (FIFO), so it can wait for the next release. One wake-up per release,
                        # not one per arrival too.
                        if wait_s > 0:
                            time.sleep(wait_s)
                        wait_s = 0.0
                first = inbox.get(timeout_s=wait_s)
                for item in [] if first is None else [first, *inbox.drain()]:
                    proxy.on_message(sender_of[item.key], item, outlets)
                names = presence.names()
                seen |= names & {"leader", "follower"}
                if seen == {"leader", "follower"} and not (names & seen) and not any(proxy.queues.values()):
                    return 0
    finally:
        proxy.close()
        if proxy.rerun is not None:
            proxy.rerun.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m netem", description="The netem proxy between the two sites.")
    p.add_argument("--scenario", type=Path, required=True)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--case")
    p.add_argument("--setting", choices=scenario.SETTINGS)
    p.add_argument("--seed", type=int)
    p.add_argument("--duration", type=float)
    p.add_argument("--run-id", required=True)
    p.add_argument("--listen", action="append", default=[])
    p.add_argument("--connect", action="append", default=[], help="unused: the proxy is the hub")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--secure", type=Path, metavar="CERTDIR",
                   help="TLS with the netem certificate from CERTDIR (teleop certs), and the run's access rules")
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="run under SCHED_FIFO at priority N (1..99; needs CAP_SYS_NICE or ulimit -r >= N)")
    recording.add_rerun_args(p, default="off")
    a = p.parse_args(argv)
    from teleop.cli import USER_ERRORS

    try:
        transport.keys(a.run_id)
        sc = scenario.load(a.scenario, a.overrides)
        rs = system.spec(sc, a.case, a.setting, a.seed, a.duration)
        transport.secured(a.secure, "netem")
        pacing.use_priority(a.rt_priority)  # before Zenoh starts its threads: they inherit it
    except (ValueError, *USER_ERRORS) as exc:
        print(f"netem: error: {exc}", file=sys.stderr)
        return 2
    if a.secure is not None:
        transport.log_to_stderr()  # TLS handshakes and access-control denials
    transport.install_sigterm_handler()
    pacing.tighten_timer_slack()  # likewise
    try:
        return run(rs, a.run_id, a.clock, tuple(a.listen) or (transport.DEFAULT_ENDPOINT,), a.out, a.secure,
                   a.rerun)
    except transport.TransportError as exc:
        print(f"netem: {exc}", file=sys.stderr)
        return 1
