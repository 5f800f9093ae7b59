"""The netem proxy: the hub every state crosses, imposing per-direction delay, loss, dropouts and
impairments (jitter, reorder, duplicate, corrupt, rate, slot: netem/impair.py).

It is the Zenoh router (the sites are its clients), subscribes to both sites' raw state keys,
and republishes each message on the other site's inbound key:
- lockstep: at once, stamped with its release time (a lost or queue-dropped message becomes a
  drop notice, and a corrupted one is followed by one, so the receiver's virtual time advances);
  the sites send batches (teleop/net/wire.py), and what one batch brings goes on batched too;
- realtime: held until its release, then forwarded; a lost message is not forwarded. The release
  time is the run's start plus the release in simulation time, on the proxy's run clock
  (teleop/net/clock.py: monotonic, anchored once at the start the leader announced), so what FIFO
  ordered leaves in that order whatever the senders' tick jitter, and a stepped wall clock (the
  proxy's or a sender's) changes no release and no plausibility test; a step is reported.
Release times come from netem.impair.schedule, the function the in-process runner calls (FIFO
unless reorder=true: never earlier than the previous release of that direction), so a profile
change applies to later messages only and never releases queued ones early. Every message (and
every duplicate) is logged to DIR/messages.csv (a restarted proxy: messages.1.csv, ...): the
columns of netem/messagelog.py's COLUMNS; fate is delivered, lost or queue_drop; sizes are the raw
message's bytes (`teleop launch` keeps them as one Parquet table: netem/messagelog.py).

Runtime control: a queryable on the run's control key answers {"op": "get"} and
{"op": "set", "direction": "d1"|"d2"|"both", "profile": SPEC}; an invalid profile is refused with
its validation error and the running one stays in force (under delay.strict, so is one that
breaks Assumption 3). An accepted change is the direction's next epoch: recorded in
DIR/epochs.jsonl and announced on the proxy's status key, with the bound its messages are
released by, before the first of them goes on (the sites judge a sample by its epoch's bound).
"""

import dataclasses
import heapq
import json
import sys
import threading
import time
from pathlib import Path

from netem import impair, messagelog
from netem.direction import Direction
from netem.impair import Impairments
from netem.loss import parse_link
from netem.profiles import DelayProfile, ProfileError
from teleop import recording
from teleop.config import system
from teleop.net import transport, wire
from teleop.net.clock import RunClock
from teleop.net.keys import Keys
from teleop.net.security import CLOCK_SKEW_NS


# Raw key of the sender -> (direction, receiving site).
ROUTES = {"leader": ("d2", "follower"), "follower": ("d1", "leader")}
ACK_GRACE_S = 2.0   # lockstep: how long after a site's done its missing messages are waited for


class Proxy:
    """The hub's logic, one message at a time: schedule it on its direction (netem/direction.py),
    log it, hold it until its release (real time) or forward it at once (lockstep), answer the
    control plane, announce each epoch and acknowledge the sites' counts; its loop is netem/serve.py."""

    def __init__(self, rs: system.RunSpec, run_id: str, clock: str, out: Path, run_clock: RunClock | None = None):
        self.link = link = system.link(rs)
        self.run_clock = run_clock or RunClock()   # every time the proxy judges or logs (real time: releases too)
        T1, T2 = rs.bounds
        self.rs, self.run_id, self.clock = rs, run_id, clock
        self.period_ns = rs.period_ns   # read per message (RunSpec computes it)
        self.mu, self.strict = rs.scenario.delay.mu, rs.scenario.delay.strict
        self.dirs = {d: Direction(d, link.delay(d), link.loss(d), link.seed, T, link.impair(d),
                                  self._longest_ns(d, link.delay(d), link.impair(d)))
                     for d, T in (("d1", T1), ("d2", T2))}
        for d in self.dirs.values():
            d.warm_up()
        self.lock = threading.Lock()
        self.rejects = {s: wire.RejectCounter(run_id=run_id, sender=s) for s in ROUTES}
        self.counts = {d: {"sent": 0, "delivered": 0, "dropped": 0, "queue_drops": 0, "duplicated": 0,
                           "corrupted": 0} for d in self.dirs}
        # Real time: what is held, per direction, a heap of (release [run clock ns], order, payload, log fields).
        self.queues: dict[str, list] = {d: [] for d in self.dirs}
        self._order = 0
        out.mkdir(parents=True, exist_ok=True)
        # A proxy restarted into the same directory (the launcher's or Compose's restart) keeps
        # its predecessor's log: messages.csv, then messages.1.csv, ...
        log_path = next(p for k in range(1000) if not (p := out / messagelog.csv_name(k)).exists())
        self.log_path = log_path
        self.log_fh = open(log_path, "x", newline="", buffering=1 << 16)
        self.log_fh.write(",".join(messagelog.COLUMNS) + "\n")  # CSV: numbers and direction names, nothing to quote
        # Each epoch of each direction, from its first message (epochs.jsonl: Assumption 3's report
        # judges each profile over the time it was in force), and announced on the proxy's status
        # key (announce_out, set by _serve): the sites judge a message by the bound of its epoch.
        self.epochs_fh = open(out / "epochs.jsonl", "a", buffering=1)
        self.announce_out = None
        self.announced: dict[str, bytes] = {}
        self.last_sim_t = 0.0
        self.rerun: recording.NetemLog | None = None
        # Plausibility (the receivers' test, teleop/site/receiver.py): before a message is scheduled,
        # its time must not lead the run's clock, or it would hold every later one (FIFO).
        self.lookahead_ns = self._lookahead_ns()
        self.newest_t_ns = dict.fromkeys(self.dirs, 0)
        self.start_ns = self.run_clock.now_ns()   # the run's start [run clock]; until the leader's is heard, ours
        self.heard_start_ns: int | None = None     # the leader's start as it announced it (its wall clock)
        self.wall_steps: list[dict] = []            # the wall clock's steps seen (watch_clock)
        self._offset_ns = 0
        self.statuses: transport.Inbox | None = None   # the sites' status (the leader's epoch; done)
        # A site closes only once the proxy has taken every message it sent (closing a session drops
        # what is still in flight, and a site's last messages count): it says done with its count,
        # and the proxy acknowledges on its own status key once it has heard that many.
        # Messages taken from each sender (refused ones too; a malformed batch is one). On an insecure
        # lockstep run, a forger on a raw key can make it reach a site's count early (by up to a batch,
        # wire.MAX_BATCH, at once): the site then closes with states in flight.
        self.heard = dict.fromkeys(ROUTES, 0)
        self.owed: dict[str, tuple[int, float]] = {}   # sender -> (the count it said done with, when): to acknowledge
        self.inbox: transport.Inbox | transport.Polled | None = None   # the sites' raw keys (_serve)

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
                prof, loss, impairments = parse_link(spec, name, self.rs.duration_s)
                if prof is not None and self.strict:
                    prof.validate(name, self.dirs[name].bound_s, self.mu, self.rs.duration_s)
                elif prof is not None:
                    prof.check_causal(name, self.rs.duration_s)
                new[name] = (prof, loss, impairments)
        except ProfileError as exc:
            return wire.encode_obj({"ok": False, "error": str(exc)})
        with self.lock:
            for name, (prof, loss, impairments) in new.items():
                d = self.dirs[name]
                prof, impairments = prof or d.profile, impairments or d.impair
                d.set(prof, loss or d.loss, impairments, self._longest_ns(name, prof, impairments),
                      self.run_clock.now_ns())
                self.lookahead_ns = max(self.lookahead_ns, self._lookahead_ns())
                if self.rerun is not None:
                    self.rerun.event(f"{name}: {d.describe()} (epoch {d.epoch})")
        return wire.encode_obj({"ok": True, **self.describe()})

    def describe(self) -> dict:
        with self.lock:
            return {"run_id": self.run_id, "clock": self.clock,
                    "directions": {d.name: {"profile": d.profile.spec, "loss": d.loss.describe(),
                                            "impairments": d.impair.describe(), "epoch": d.epoch, "bound_s": d.bound_s,
                                            **self.counts[d.name]} for d in self.dirs.values()},
                    "rejected": {s: r.rejected for s, r in self.rejects.items()}}

    def on_message(self, sender: str, item: transport.Received, outlets) -> None:
        """Schedule, log and forward (lockstep) or hold (real time) what one sample brought: in
        lockstep a batch of messages (teleop/net/wire.py), forwarded as batches of at most
        wire.MAX_BATCH (drop notices and copies included); in real time one message."""
        payloads = self.rejects[sender].messages(item.payload, batched=self.clock == "lockstep")
        self.heard[sender] += max(1, len(payloads))   # a malformed batch counts as one
        recv_ns = self.run_clock.from_wall(item.recv_wall_ns)   # stamped just before: on the run's clock
        for payload in payloads:
            self._on_state(sender, payload, recv_ns, outlets)

    def _on_state(self, sender: str, payload: bytes, recv_ns: int, outlets) -> None:
        msg = self.rejects[sender].try_decode(payload)
        if msg is None or msg.release_ns is not None or msg.dropped:
            return
        direction, _ = ROUTES[sender]
        if not self._plausible(direction, msg):
            self.rejects[sender].reject("future")
            return
        size = len(payload)
        with self.lock:
            d = self.dirs[direction]
            rel, fate, copy_rel, corrupt, copy_fate, epoch = d.schedule(msg.seq, msg.t_ns, size, recv_ns)
        if d.opened is not None:
            self._opened(d.opened)
            d.opened = None
        counts = self.counts[direction]
        counts["sent"] += 1
        if fate != impair.DELIVERED:
            counts["dropped"] += 1
            counts["queue_drops"] += fate == impair.QUEUE_DROP
            if self.clock == "lockstep":
                self._notice(outlets[direction], msg, rel, epoch)
            self._log(direction, msg, recv_ns, rel, fate, False, False, size, None, epoch)
            return
        payload = self._payload(msg, rel, epoch)
        if corrupt:
            payload = d.corrupted(msg.seq, payload)
            counts["corrupted"] += 1
        copies = [(rel, False, payload)]
        if copy_rel >= 0 and copy_fate == impair.DELIVERED:
            counts["duplicated"] += 1
            copy = self._payload(msg, copy_rel, epoch)
            copies.append((copy_rel, True, d.corrupted(msg.seq, copy) if corrupt else copy))
        elif copy_rel >= 0:
            counts["queue_drops"] += 1
            self._log(direction, msg, recv_ns, copy_rel, impair.QUEUE_DROP, True, corrupt,
                      size, None, epoch)
        for release, is_copy, data in copies:
            if self.clock == "lockstep":
                outlets[direction].put(data)
                counts["delivered"] += 1
                self._log(direction, msg, recv_ns, release, fate, is_copy, corrupt, size,
                          self.run_clock.now_ns(), epoch)
            else:
                self._order += 1   # ties leave in the order scheduled: FIFO holds on equal releases too
                heapq.heappush(self.queues[direction], (self.start_ns + release, self._order, data,
                                                        msg, recv_ns, release, is_copy, corrupt,
                                                        size, epoch))
        if corrupt and self.clock == "lockstep":
            self._notice(outlets[direction], msg, rel, epoch)  # the receiver rejects the payload: time goes on

    def _longest_ns(self, direction: str, profile: DelayProfile, impairments: Impairments) -> int:
        """The longest delay the direction's link imposes under profile and impairments
        (system.longest_delay_s) [ns]."""
        ls = dataclasses.replace(self.link, **{direction: profile, f"impair{direction[-1]}": impairments})
        return int(system.longest_delay_s(self.rs, ls, direction, wire.MAX_PAYLOAD_BYTES) * 1e9)

    def _lookahead_ns(self) -> int:
        """Lockstep: how far a site may run ahead of the other: the longest delay the link imposes
        (under the profiles in force)."""
        return max(d.longest_ns for d in self.dirs.values()) + 2 * self.rs.period_ns

    def _opened(self, epoch: dict) -> None:
        """An epoch's first message is scheduled: record the epoch, and announce it to the sites
        before any of its messages goes on (the same link, in order), with the lookahead in force."""
        self.epochs_fh.write(json.dumps({k: epoch[k] for k in ("direction", "epoch", "from_t_ns", "profile")}) + "\n")
        if epoch["epoch"] == 0:
            return   # the sites know the starting link
        self.announced[epoch["direction"]] = wire.encode_obj({**epoch, "lookahead_ns": self.lookahead_ns})
        self.reannounce()

    def reannounce(self) -> None:
        """(Again) the newest epoch of each direction: a real-time status may be dropped under load."""
        if self.announce_out is not None:
            for payload in self.announced.values():
                self.announce_out.put(payload)

    def _plausible(self, direction: str, msg: wire.StateMessage) -> bool:
        """Lockstep: within the lookahead of the other direction's newest time (a site runs ahead of
        the other by at most the delay bound). Real time: not ahead of the time since the run's start
        (the leader's epoch, on the run clock) by more than the clock skew the sites allow."""
        if self.clock == "lockstep":
            other = "d1" if direction == "d2" else "d2"
            limit = self.newest_t_ns[other] + self.lookahead_ns
        else:
            self.hear_status()
            limit = self.run_clock.now_ns() - self.start_ns + CLOCK_SKEW_NS
        if msg.t_ns > limit or msg.seq * self.period_ns > limit:
            return False
        self.newest_t_ns[direction] = max(self.newest_t_ns[direction], msg.t_ns)
        return True

    def hear_status(self) -> None:
        """The sites' status reports: the leader's epoch (the run's clock), and a site's done with
        the count of messages it sent (to acknowledge once they are all heard: acknowledge)."""
        for item in [] if self.statuses is None else self.statuses.drain():
            try:
                report = wire.decode_obj(item.payload)
            except wire.WireError:
                continue
            site, start, sent = report.get("site"), report.get("start_wall_ns"), report.get("sent")
            if site not in ROUTES or not item.key.endswith(f"/{site}/status"):
                continue   # a status names its own sender
            if site == "leader" and isinstance(start, int) and not isinstance(start, bool) and start != self.heard_start_ns:
                # Converted once (the leader repeats it every second): a later wall-clock step moves nothing.
                self.heard_start_ns, self.start_ns = start, self.run_clock.from_wall(start)
            if report.get("kind") == "done" and isinstance(sent, int) and not isinstance(sent, bool):
                self.owed[site] = (sent, time.monotonic())

    def acknowledge(self, inbox: transport.Inbox, keys: Keys, outlet) -> None:
        """Tell each site that said done that what it sent has reached the proxy. Lockstep: once
        every message it counted has been heard (a blocking link drops none), or ACK_GRACE_S after
        its done if some never come. Real time: at once, since its messages travel ahead of its
        done on the same link (same priority, in order) and a dropping link may have lost some."""
        self.hear_status()
        now = time.monotonic()
        for site, (sent, since) in list(self.owed.items()):
            limit = inbox.limits.get(keys.raw(site))
            heard = self.heard[site] + (0 if limit is None else limit.limited)   # refused by the rate limit: heard
            if heard >= sent or self.clock == "realtime" or now - since > ACK_GRACE_S:
                outlet.put(wire.encode_obj({"kind": "heard", "site": site, "count": self.heard[site]}))
                del self.owed[site]

    @staticmethod
    def _payload(msg: wire.StateMessage, rel: int, epoch: int) -> bytes:
        (p0, p1), (v0, v1), (w0, w1), (f0, f1) = msg.pos, msg.vel, msg.wave, msg.force
        return wire.encode_state(msg.run_id, msg.sender, msg.seq, msg.t_ns, msg.wall_ns, p0, p1, v0, v1, rel, epoch,
                                 False, w0, w1, f0, f1, msg.energy)

    @staticmethod
    def _notice(outlet, msg: wire.StateMessage, rel: int, epoch: int) -> None:
        """Lockstep: an empty notice for a message the receiver will not get, so its virtual time advances."""
        outlet.put(wire.encode(wire.StateMessage(msg.run_id, msg.sender, msg.seq, msg.t_ns, msg.wall_ns, (0.0, 0.0),
                                                 (0.0, 0.0), release_ns=rel, epoch=epoch, dropped=True)))

    def release_due(self, outlets) -> int | None:
        """Forward every held message whose release time (run clock) has come; the next one's time, if any."""
        nxt = None
        now = self.run_clock.now_ns
        for direction, q in self.queues.items():
            if q and q[0][0] <= now():
                outlet, counts = outlets[direction], self.counts[direction]
                while q and q[0][0] <= now():
                    _, _, data, msg, recv, rel, is_copy, corrupt, size, epoch = heapq.heappop(q)
                    outlet.put(data)
                    counts["delivered"] += 1
                    self._log(direction, msg, recv, rel, impair.DELIVERED, is_copy, corrupt, size, now(), epoch)
            if q and (nxt is None or q[0][0] < nxt):
                nxt = q[0][0]
        return nxt

    def watch_clock(self) -> None:
        """Note a step of the wall clock: its distance from the run clock changed by more than the
        clock skew the processes allow since the last step noted. Nothing the proxy judges reads
        the wall clock; the note (stderr, clock.json) says when and by how much this host's wall
        clock parted from the run's times, for whoever compares them with it."""
        offset = self.run_clock.offset_ns()
        if abs(offset - self._offset_ns) > CLOCK_SKEW_NS:
            t_s = (self.run_clock.now_ns() - self.start_ns) * 1e-9
            step = {"t_s": round(t_s, 6), "step_s": (offset - self._offset_ns) * 1e-9}
            self.wall_steps.append(step)
            self._offset_ns = offset
            print(f"netem: the wall clock stepped by {step['step_s']:+.3f} s at t = {t_s:.3f} s "
                  "(the run goes on by its monotonic clock)", file=sys.stderr, flush=True)

    def _log(self, direction, msg, recv_wall, rel, fate, is_copy, corrupt, size, forward_wall, epoch):
        release_wall = self.start_ns + rel   # the scheduled release on the run clock
        dropped = fate != impair.DELIVERED
        self.log_fh.write(f"{direction},{msg.seq},{msg.t_ns},{msg.wall_ns},{recv_wall},{rel},{release_wall},"
                          f"{'' if forward_wall is None else forward_wall},{int(dropped)},{epoch},{messagelog.FATES[fate]},"
                          f"{int(is_copy)},{int(corrupt)},{size}\n")
        if self.rerun is not None:
            self.rerun.message(direction, msg.t_ns, msg.wall_ns, rel, forward_wall, dropped)

    def refused(self) -> dict:
        """What the proxy's bounded queues refused: the sites' messages its inbox dropped when full
        (counted in lockstep; in real time Zenoh's ring drops its oldest uncounted: None), the
        status reports likewise, and what the rate limits dropped, per sender."""
        inbox, statuses = self.inbox, self.statuses
        return {"inbound_overflows": getattr(inbox, "overflows", None),
                "status_overflows": None if statuses is None else statuses.overflows,
                "rate_limited": {s: 0 if inbox is None or (limit := inbox.limits.get(k)) is None else limit.limited
                                 for s, k in ((s, Keys(self.run_id).raw(s)) for s in ROUTES)}}

    def close(self, outcome: str) -> None:
        """The log closed; rejected.json (what each sender's raw key carried that was refused, by
        reason; future: see _plausible) and meta.json (how the proxy ended and what its queues
        refused) written."""
        self.log_fh.close()
        self.epochs_fh.close()
        out = self.log_path.parent
        # What each sender's raw key carried that was refused, by reason (future: see _plausible).
        (out / "rejected.json").write_text(json.dumps({s: r.counts() for s, r in self.rejects.items()}, indent=2) + "\n")
        (out / "clock.json").write_text(json.dumps({"wall_steps": self.wall_steps}, indent=2) + "\n")
        # A proxy restarted into the same directory writes meta.1.json beside its messages.1.csv, ...
        meta = {"process": "netem", "run_id": self.run_id, "clock": self.clock, "outcome": outcome, **self.refused()}
        (out / f"{self.log_path.stem.replace('messages', 'meta', 1)}.json").write_text(json.dumps(meta, indent=2) + "\n")
