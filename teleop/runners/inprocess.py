"""The in-process runner: both sites stepped in one process, exchanging samples as the network would.

Per exchange tick j (time t_j = j·period), exactly as the networked sites do it:
1. each site sends its state at t_j; the link decides its fate and release as the proxy does
   (netem/loss.py, netem/impair.py: delay d(t_j), jitter, rate, FIFO unless reorder, slots), all
   decided up front since they depend on the seed and the message alone;
2. each site takes the messages released by t_j in release order (lost, queue-dropped and
   corrupted ones are never used; one older than the sample held is not used either); before
   the first, it holds zero (the empty delay line of SPEC §6) or the other's initial state;
3. each site integrates its plant and controller to t_{j+1}: one call of teleop.link.exchange (supervise,
   leader_tick or follower_tick, record), the same call a networked site makes.
"""

import collections
import copy
import hashlib
import pickle
import threading
from dataclasses import dataclass

import numpy as np

from follower_site import site as fsite
from leader_site import site as lsite
from netem import impair
from netem.loss import STREAMS, loss_mask
from teleop.config import system
from teleop.kernels.body import BODY_WIDTH, REMOTE_WIDTH
from teleop.kernels.jit import NO_RUNTIME, kernel, specialize
from teleop.link import supervision as sv
from teleop.link.exchange import ARRIVED_WIDTH, CHAN_WIDTH, exchanges, law_tag, tick_time
from teleop.net import wire
from teleop.results import realised, trajectory
from teleop.results.metrics import channel_metrics, figure8, supervision_metrics

MAX_EVENTS = 4096


@kernel
def _receive(j, period_ns, rel, drop, order, msgs, p, held, due, arrived, counts):
    """Take every message released by t_j, in order of release (then seq; order is that order):
    the newest due (lost or not) and the newest delivered. A delivered message older than the one
    held is not used (counts[0]: reordered); the others are copied into arrived ([seq, t, body];
    it has a row for every message). Returns (next position in order, held, due, number delivered)."""
    t_ns = j * period_ns
    n = 0
    while p < order.shape[0] and rel[order[p]] <= t_ns:
        k = order[p]   # k <= j: a message is never released before it is sent
        p += 1
        if k > due:
            due = k
        if drop[k]:
            continue
        if k <= held:
            counts[0] += 1
            continue
        held = k
        arrived[n, 0] = k
        arrived[n, 1] = tick_time(k, period_ns)
        for i in range(BODY_WIDTH):
            arrived[n, 2 + i] = msgs[k, i]
        n += 1
    return p, held, due, n


@kernel
def _event(events, n_events, t, site, ev):
    if ev[0] != 0.0:
        k = n_events[0]
        if k < events.shape[0]:
            events[k, 0], events[k, 1], events[k, 2], events[k, 3], events[k, 4] = t, site, ev[1], ev[2], ev[3]
        n_events[0] = k + 1


def _run(n_ticks, period_ns, n_sub,
         x_m, c_m, pp_m, sp_m, lp_m, tau_h_w, sv_m,
         s_f, c_f, pp_f, sp_f, lp_f, f_e_w, sv_f,
         p1, p2, rel1, rel2, order1, order2, drop1, drop2, hold_initial, alive,
         rec_m, rec_f, events, n_events, counts1, counts2, work):
    """The whole run, both sites; LEADER_EXCHANGE and FOLLOWER_EXCHANGE (the scheme's, from
    teleop.link.exchange.exchanges) are bound by `run_kernel`. Compiled without Numba's runtime,
    as the exchanges are: `work` (see `workspace`) holds every array it needs. alive: what the
    exchanges are told of the peer's liveliness, True (in-process nothing can die); an argument,
    not the constant, so that Numba types it as a networked site's (a bool, not the literal True)
    and one compiled exchange serves both."""
    (msg_m, msg_f, remote_at_f, remote_at_l, chan_m, chan_f, sup_m, kf_m, sup_f, kf_f, arrived_m, arrived_f,
     used_m, used_f, ev) = work
    h = period_ns * 1e-9 / n_sub
    if hold_initial:
        lsite.outgoing(x_m, sp_m, remote_at_f)
        fsite.outgoing(s_f, sp_f, remote_at_l)
    lsite.outgoing(x_m, sp_m, msg_m[0])
    fsite.outgoing(s_f, sp_f, msg_f[0])
    held_m = -1
    held_f = -1
    due_m = -1
    due_f = -1
    next_m = 0
    next_f = 0
    for j in range(n_ticks):
        t_ns = j * period_ns
        t0 = tick_time(j, period_ns)
        next_m, held_m, due_m, n_m = _receive(j, period_ns, rel2, drop2, order2, msg_m, next_m, held_m, due_m,
                                              arrived_m, counts2)
        next_f, held_f, due_f, n_f = _receive(j, period_ns, rel1, drop1, order1, msg_f, next_f, held_f, due_f,
                                              arrived_f, counts1)
        age_f = (t_ns - held_f * period_ns) * 1e-9 if held_f >= 0 else np.nan
        age_m = (t_ns - held_m * period_ns) * 1e-9 if held_m >= 0 else np.nan
        LEADER_EXCHANGE(arrived_f, n_f, remote_at_l, x_m, c_m, pp_m, sp_m, lp_m, tau_h_w, sv_m, sup_m, kf_m, chan_m, t0, h,
                        n_sub, alive, p1[0], p1[1], p1[2], p1[3], age_f, float(due_f), used_m, ev, rec_m[j], msg_m[j + 1])
        _event(events, n_events, t0, 0, ev)
        FOLLOWER_EXCHANGE(arrived_m, n_m, remote_at_f, s_f, c_f, pp_f, sp_f, lp_f, f_e_w, sv_f, sup_f, kf_f, chan_f, t0, h,
                          n_sub, alive, p2[0], p2[1], p2[2], p2[3], age_m, float(due_m), used_f, ev, rec_f[j], msg_f[j + 1])
        _event(events, n_events, t0, 1, ev)


def workspace(n_ticks: int, sv_m, sv_f) -> tuple:
    """Every array `_run` works in: the messages each site sent (row j: the body sent at t_j;
    leader → follower through d2, follower → leader through d1), what each holds of the other,
    the channel energies, the supervisors' and estimators' states, the delivered rows of a tick
    (room for every message: a link that comes back releases its backlog in one tick; only the
    rows a burst uses are ever touched), what the laws get, the event slot."""
    sup_m, kf_m = sv.new_state(sv_m)
    sup_f, kf_f = sv.new_state(sv_f)
    return (np.empty((n_ticks + 1, BODY_WIDTH)), np.empty((n_ticks + 1, BODY_WIDTH)), np.zeros(BODY_WIDTH),
            np.zeros(BODY_WIDTH), np.zeros(CHAN_WIDTH), np.zeros(CHAN_WIDTH), sup_m, kf_m, sup_f, kf_f,
            np.empty((n_ticks + 1, ARRIVED_WIDTH)), np.empty((n_ticks + 1, ARRIVED_WIDTH)), np.empty(REMOTE_WIDTH),
            np.empty(REMOTE_WIDTH), np.zeros(4))


_kernels: dict = {}


def run_kernel(scheme):
    """The compiled run of a scheme (`_run` with its exchanges), once per pair of laws."""
    key = (scheme.leader.law, scheme.follower.law)
    if key not in _kernels:
        leader, follower = exchanges(scheme)
        _kernels[key] = specialize(_run, law_tag(scheme.leader.law, scheme.follower.law), NO_RUNTIME,
                                   LEADER_EXCHANGE=leader, FOLLOWER_EXCHANGE=follower)
    return _kernels[key]


@dataclass(frozen=True)
class Result:
    spec: system.RunSpec
    trajectory: dict[str, np.ndarray]
    metrics: dict[str, float]
    link_series: dict | None = None   # direction -> (send time, imposed, achieved delay) [s]: link.png


@dataclass(frozen=True)
class Imposed:
    """What the link does to one direction's messages 0..n−1, as the proxy decides it (netem/impair.py)."""

    release_ns: np.ndarray   # (n,) int64
    fate: np.ndarray         # (n,) int64: DELIVERED, LOST, QUEUE_DROP
    copy_release_ns: np.ndarray   # (n,) int64, -1: not duplicated
    corrupt: np.ndarray      # (n,) bool
    copy_fate: np.ndarray    # (n,) int64
    lost_by_model: np.ndarray     # (n,) bool: lost by the loss model, dropout windows aside

    @property
    def unusable(self) -> np.ndarray:
        """Never used by the receiver: lost, queue-dropped or corrupted (rejected by its decoder)."""
        return (self.fate != impair.DELIVERED) | self.corrupt

    def counts(self, reordered: int) -> dict[str, int]:
        copies = (self.copy_release_ns >= 0) & (self.copy_fate == impair.DELIVERED) & (self.fate == impair.DELIVERED)
        return {"sent": int(self.fate.size), "lost": int(np.sum(self.fate == impair.LOST)),
                "queue_drops": int(np.sum(self.fate == impair.QUEUE_DROP)
                                   + np.sum((self.copy_release_ns >= 0) & (self.copy_fate == impair.QUEUE_DROP))),
                "corrupted": int(np.sum(self.corrupt & (self.fate == impair.DELIVERED)) + np.sum(copies & self.corrupt)),
                "duplicated": int(np.sum(copies & ~self.corrupt)), "reordered": int(reordered)}


def impose(rs: system.RunSpec, link: system.LinkSetup, direction: str, run_id: str) -> Imposed:
    """The link's decisions for every message of a direction (loss, then netem.impair.schedule);
    run_id sets the messages' wire size, which a rate limit serialises."""
    n = rs.n_ticks
    code, params, windows = link.loss(direction).compiled()
    stream = STREAMS[direction]
    lost = loss_mask(code, params, link.seed, stream, windows, n, rs.period_ns)
    by_model = lost if len(windows) == 0 else loss_mask(code, params, link.seed, stream, np.zeros((0, 2)), n,
                                                         rs.period_ns)
    seq = np.arange(n, dtype=np.int64)
    sender = "follower" if direction == "d1" else "leader"
    sizes = wire.state_sizes(run_id, sender, seq, seq * rs.period_ns)
    dcode, dparams, dkt, dkd = link.delay(direction).compiled()
    out = impair.schedule_all(sizes, lost, rs.period_ns, link.seed, stream, dcode, dparams, dkt, dkd,
                              link.impair(direction).compiled())
    return Imposed(out[:, 0], out[:, 1], out[:, 2], out[:, 3] != 0, out[:, 4], by_model)


# A study's runs that share a network (Test C: the three settings of each case and seed) find its
# decisions made: this process keeps the networks it decided last, NETWORKS_BYTES of them at most
# (a network of 100 s at 1 kHz is ~15 MB); one larger than that is used and not kept.
NETWORKS_BYTES = 128 * 2**20
SIMULATE_RUN_ID = "simulate"   # a run's id unless its caller names one (only a rate limit reads it)
_networks: collections.OrderedDict[bytes, "Network"] = collections.OrderedDict()
_networks_lock = threading.Lock()   # a Dask worker may run tasks on several threads


@dataclass(frozen=True)
class Network:
    """What the link does to a run's messages, both directions: the decisions (Imposed), the order
    of their releases, and the link's reports (realised.simulated) by number of reordered
    messages, added the first time a run asks for one. Shared by the runs of one network, which
    only read its arrays."""

    imposed: dict[str, Imposed]
    order: dict[str, np.ndarray]
    reports: dict[tuple[str, int], tuple[dict, tuple]]

    def report(self, rs: system.RunSpec, link: system.LinkSetup, direction: str, reordered: int) -> tuple[dict, tuple]:
        """realised.simulated of a direction (a copy of the report: it goes into a run's metrics)."""
        key = direction, reordered
        if key not in self.reports:
            self.reports[key] = realised.simulated(rs, link, direction, self.imposed[direction], reordered)
        report, series = self.reports[key]
        return copy.deepcopy(report), series

    @property
    def nbytes(self) -> int:
        """The memory its arrays hold (a view counts as the array it views)."""
        arrays = [a for imp in self.imposed.values() for a in vars(imp).values()]
        arrays += [*self.order.values(), *(a for _, series in self.reports.values() for a in series)]
        held = {id(base): base.nbytes for a in arrays for base in [a if a.base is None else a.base]}
        return sum(held.values())


def network_key(rs: system.RunSpec, link: system.LinkSetup, run_id: str) -> bytes:
    """What names a run's network: everything impose and the reports read (the run's length and
    period, the run id, the link). Runs with the same key share one Network (teleop.studies.tasks
    puts them in one task, so that one worker decides it once)."""
    return hashlib.blake2b(pickle.dumps((rs.n_ticks, rs.period_ns, run_id, link.seed, link.d1.compiled(),
                                         link.d2.compiled(), link.loss1.compiled(), link.loss2.compiled(),
                                         link.impair1, link.impair2))).digest()


def network(rs: system.RunSpec, link: system.LinkSetup, run_id: str) -> Network:
    """The link's decisions for a run (impose, both directions), made once per network and process
    (network_key)."""
    key = network_key(rs, link, run_id)
    with _networks_lock:
        kept = _networks.pop(key, None)
        if kept is not None:
            _networks[key] = kept   # the newest again
            return kept
    imposed = {d: impose(rs, link, d, run_id) for d in ("d1", "d2")}
    order = {d: np.argsort(imposed[d].release_ns, kind="stable").astype(np.int64) for d in imposed}
    made = Network(imposed, order, {})
    with _networks_lock:
        _networks[key] = made
        sizes = {k: net.nbytes for k, net in _networks.items()}
        while _networks and sum(sizes.values()) > NETWORKS_BYTES:
            del sizes[next(iter(_networks))]
            _networks.popitem(last=False)
    return made


def forget_networks() -> None:
    """Drop the kept networks (the bench times a run as a lone command meets it)."""
    with _networks_lock:
        _networks.clear()


def simulate(rs: system.RunSpec, run_id: str = SIMULATE_RUN_ID) -> Result:
    """Run one scenario in-process; returns the aligned trajectory and the Figure 8 metrics (with
    `link`: per direction, what was imposed and how Assumption 3 holds). run_id: only the wire size
    of the messages, under a rate limit (a lockstep run with the same id imposes the same)."""
    L, F, link = system.leader(rs), system.follower(rs), system.link(rs)
    n = rs.n_ticks
    x_m, s_f = L.x0.copy(), F.s0.copy()
    # At least two rows, so that they are a column-major record whatever n (numpy calls a record of
    # one row C-contiguous too, and Numba would compile another run for it); n of them are used.
    rec_m = trajectory.records(max(n, 2), trajectory.width(rs.scheme, "leader"))
    rec_f = trajectory.records(max(n, 2), trajectory.width(rs.scheme, "follower"))
    net = network(rs, link, run_id)
    imposed, order = net.imposed, net.order
    counts = {d: np.zeros(1, np.int64) for d in imposed}
    events = np.zeros((MAX_EVENTS, 5))
    n_events = np.zeros(1, np.int64)
    sv_m, sv_f = system.supervision(rs, "leader"), system.supervision(rs, "follower")
    run_kernel(rs.scheme)(n, rs.period_ns, rs.scenario.run.substeps,
               x_m, L.c0, L.plant, L.site, L.control, L.tau_h_windows, sv_m,
               s_f, F.c0, F.plant, F.site, F.control, F.f_e_windows, sv_f,
               link.d1.compiled(), link.d2.compiled(), imposed["d1"].release_ns, imposed["d2"].release_ns,
               order["d1"], order["d2"], imposed["d1"].unusable, imposed["d2"].unusable, link.hold_initial, True,
               rec_m, rec_f, events, n_events, counts["d1"], counts["d2"], workspace(n, sv_m, sv_f))
    if n_events[0] > MAX_EVENTS:
        raise RuntimeError(f"the link changed state {n_events[0]} times, more than the {MAX_EVENTS} recorded")
    t = np.arange(n) * (rs.period_ns * 1e-9)
    traj = trajectory.assemble(rs.scheme, t, rec_m[:n], rec_f[:n])
    # An events row is [t, site, from, to, reason]: its tail reads as sv.event's [_, from, to, reason].
    evs = [sv.event(e[0], sv.SITES[int(e[1])], e[1:]) for e in events[:n_events[0]]]
    a3 = system.assumption3(rs, link)
    reports = {d: net.report(rs, link, d, int(counts[d][0])) for d in ("d1", "d2")}
    metrics = {**figure8(traj, rs.scenario.coupling.k_g),
               **channel_metrics(traj, rs.scenario.coupling.k_g, rs.period_ns * 1e-9), "events": evs,
               "supervision": supervision_metrics(traj, rs.period_ns * 1e-9, truth_known=True),
               "link": {d: {"assumption3": a3[d], "realised": reports[d][0]} for d in ("d1", "d2")}}
    return Result(rs, traj, metrics, {d: reports[d][1] for d in reports})
