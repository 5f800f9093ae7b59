"""The in-process runner: both sites stepped in one process, exchanging samples as the network would.

Per exchange tick j (time t_j = j·period), exactly as the networked sites do it:
1. each site sends its state at t_j; the link decides its fate and release as the proxy does
   (netem/loss.py, netem/impair.py: delay d(t_j), jitter, rate, FIFO unless reorder, slots), all
   decided up front since they depend on the seed and the message alone (teleop.runners.networks);
2. each site takes the messages released by t_j in release order (lost, queue-dropped and
   corrupted ones are never used; one older than the sample held is not used either); before
   the first, it holds zero (the empty delay line of SPEC §6) or the other's initial state;
3. each site integrates its plant and controller to t_{j+1}: one call of teleop.link.exchange (supervise,
   leader_tick or follower_tick, record), the same call a networked site makes.

A site's tick j needs of the other only the messages released by t_j, which the other sent a
delay earlier, so the two sites need not run tick by tick side by side: each may run ahead of the
other by as many ticks as the link's delay allows (`_runnable`). In one thread (`_run`) they take
turns, each running every tick it may; with threads=2 (`teleop simulate` on two cores or more)
each runs in a thread of its own (`_site_thread`), publishing its progress as it goes
(teleop/kernels/atomic.py). A site computes the same ticks from the same messages either way, so
every run is the same bits in one thread or two, and the same as a networked site's.
"""

import threading
import time
from dataclasses import dataclass

import numpy as np

from follower_site import site as fsite
from leader_site import site as lsite
from netem import profiles
from teleop import host
from teleop.config import system
from teleop.kernels.body import BODY_WIDTH, REMOTE_WIDTH
from teleop.kernels.atomic import load_acquire, store_release
from teleop.kernels.jit import NO_RUNTIME, kernel, specialize
from teleop.link import supervision as sv
from teleop.link.exchange import ARRIVED_WIDTH, CHAN_WIDTH, exchanges, law_tag, tick_time
from teleop.results import trajectory
from teleop.results.metrics import channel_metrics, figure8, supervision_metrics
from teleop.results.task import task_metrics
from teleop.runners import networks
from teleop.runners.concurrency import concurrently

MAX_EVENTS = 4096
# Where each site publishes how many of its ticks it has run, in a `progress` array (leader, follower):
# 128 bytes apart (a pair of cache lines, which the CPU fetches together), so that one site's
# publishing does not take the lines the other writes.
PROGRESS = (0, 16)
# Every PUBLISH ticks (and at a call's last): the other thread, when it waits, reads the cache line
# a site publishes in, which then has to come back for the next: publishing every tick would make
# that traffic a large share of the tick.
PUBLISH = 16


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


@kernel(inline="always")
def _runnable(earliest, other_done, period_ns, n_ticks):
    """How many of its ticks a site may have run while the other has run `other_done`: every tick
    before the first release of a message the other has not sent yet. The other's tick k−1 writes
    its message k, so messages 0..other_done exist; earliest[m] is the first release of any message
    from m on (earliest[0] is the first of all), and tick j takes those released by t_j."""
    if other_done + 1 >= earliest.shape[0]:
        return n_ticks
    return min(n_ticks, (earliest[other_done + 1] + period_ns - 1) // period_ns)


@kernel(**NO_RUNTIME)
def _start(x_m, sp_m, s_f, sp_f, hold_initial, remote_at_l, remote_at_f, msg_m, msg_f):
    """Before tick 0: each site's first message (its state at t_0), and, with hold_initial, what
    each holds of the other before the first arrives (the other's initial state)."""
    if hold_initial:
        lsite.outgoing(x_m, sp_m, remote_at_f)
        fsite.outgoing(s_f, sp_f, remote_at_l)
    lsite.outgoing(x_m, sp_m, msg_m[0])
    fsite.outgoing(s_f, sp_f, msg_f[0])


def _site_ticks(j0, j1, done, period_ns, n_sub, state, c, pp, sp, lp, windows, par, delay, rel, order, drop,
                msgs_in, msgs_out, alive, cursor, counts, events, n_events, rec, held, chan, sup, kf, arrived, used,
                ev):
    """One site's ticks j0..j1−1 (EXCHANGE, the site's, and SITE, 0 for the leader and 1 for the
    follower, are bound by `site_kernels`): receive what the other's messages (msgs_in) release by
    t_j, run the exchange, note its event, and publish how many ticks it has run (in
    done[PROGRESS[site]], with store_release: its messages are written before) every PUBLISH ticks
    and at the last. cursor = [position in order, held, due] between calls. The other site must
    have run every tick whose message one of these takes (`_runnable`); the two sites share
    nothing else, so they may run in either order or at once. alive: True (in-process nothing
    dies), an argument so that Numba types it as a networked site's (a bool, not a literal) and
    one compiled exchange serves both."""
    h = period_ns * 1e-9 / n_sub
    mine = PROGRESS[int(SITE)]
    p, got, due = cursor[0], cursor[1], cursor[2]
    for j in range(j0, j1):
        t_ns = j * period_ns
        t0 = tick_time(j, period_ns)
        p, got, due, n = _receive(j, period_ns, rel, drop, order, msgs_in, p, got, due, arrived, counts)
        age = (t_ns - got * period_ns) * 1e-9 if got >= 0 else np.nan
        EXCHANGE(arrived, n, held, state, c, pp, sp, lp, windows, par, sup, kf, chan, t0, h, n_sub, alive,
                 delay[0], delay[1], delay[2], delay[3], age, float(due), used, ev, rec[j], msgs_out[j + 1])
        _event(events, n_events, t0, SITE, ev)
        if (j + 1) % PUBLISH == 0 or j + 1 == j1:
            store_release(done, mine, j + 1)
    cursor[0], cursor[1], cursor[2] = p, got, due


def _site_thread(n_ticks, earliest, done, patience, args):
    """A site's ticks in a thread of its own, the other site's in another (TICKS, its
    `_site_ticks`, and SITE are bound by `thread_kernels`): it runs, from where it is, every tick the
    other's published progress allows (`_runnable`; args: TICKS's arguments after done), and
    waits for more by reading that progress again. Returns whether it ran every tick; False after
    `patience` reads since it last ran a tick (the other thread is slow or not running: its
    caller sleeps in Python, which frees the core and sees the other fail, and calls again)."""
    mine = PROGRESS[int(SITE)]
    theirs = PROGRESS[1 - int(SITE)]
    period_ns = args[0]
    at = done[mine]
    waited = 0
    while at < n_ticks:
        upto = _runnable(earliest, load_acquire(done, theirs), period_ns, n_ticks)
        if upto <= at:
            waited += 1
            if waited > patience:
                return False
            continue
        waited = 0
        TICKS(at, upto, done, *args)
        at = upto
    return True


def _run(n_ticks, period_ns, leader, follower, earliest1, earliest2, done):
    """The whole run in one thread: the sites take turns, each running every tick it may
    (`_runnable`) before the other's turn. LEADER_TICKS and FOLLOWER_TICKS (`_site_ticks` of each
    site) are bound by `run_kernel`; leader and follower are their arguments after (j0, j1, done)."""
    done_m = 0
    done_f = 0
    while done_m < n_ticks or done_f < n_ticks:
        upto = _runnable(earliest1, done_f, period_ns, n_ticks)
        if upto > done_m:
            LEADER_TICKS(done_m, upto, done, *leader)
            done_m = upto
        upto = _runnable(earliest2, done_m, period_ns, n_ticks)
        if upto > done_f:
            FOLLOWER_TICKS(done_f, upto, done, *follower)
            done_f = upto


def site_workspace(n_ticks: int, par) -> tuple:
    """Every array a site's ticks work in but its record (the arguments of `_site_ticks` from
    `held` on): what it holds of the other, its channel energy [E_in, E_out], its supervisor's and
    estimator's states, the delivered rows of a tick (room for every message: a link that comes
    back releases its backlog in one tick; only the rows a burst uses are ever touched), what its
    law gets, its event slot."""
    held, chan, sup, kf, used, ev = apart(np.zeros(BODY_WIDTH), np.zeros(CHAN_WIDTH), *sv.new_state(par),
                                          np.zeros(REMOTE_WIDTH), np.zeros(4))
    return held, chan, sup, kf, np.empty((n_ticks + 1, ARRIVED_WIDTH)), used, ev


def apart(*arrays: np.ndarray) -> list[np.ndarray]:
    """Copies of small vectors, each in cache lines of its own, 128 bytes at least from any other
    allocation: the two sites' threads write their own state every tick, and arrays that malloc
    puts side by side would have them write the same cache lines (false sharing). A copy has the
    vector's Numba type (1-D, C, aligned, writeable), so the compiled code is the same."""
    if any(a.ndim != 1 for a in arrays):
        raise ValueError("apart copies vectors only (a copy of another shape would change its layout)")
    slots = [-(-a.nbytes // 64) * 64 for a in arrays]
    buf = np.zeros(sum(slots) + 320, np.uint8)
    at = 128 + (-(buf.ctypes.data + 128) % 64)
    out = []
    for a, slot in zip(arrays, slots):
        view = buf[at:at + a.nbytes].view(a.dtype).reshape(a.shape)
        view[...] = a
        out.append(view)
        at += slot
    return out


_kernels: dict = {}


def _each_site(kind: str, template, scheme, options: dict, name: str, bound: tuple) -> tuple:
    """(leader's, follower's) `template` with SITE (0.0, 1.0) and `name` bound to bound's item of
    the site, once per kind and pair of laws (specialize reads the bound kernels' files)."""
    key = (kind, scheme.leader.law, scheme.follower.law)
    if key not in _kernels:
        parts = zip(sv.SITES, (scheme.leader, scheme.follower), bound)
        _kernels[key] = tuple(specialize(template, f"{site}_{law_tag(part.law)}", options, SITE=float(i), **{name: b})
                              for i, (site, part, b) in enumerate(parts))
    return _kernels[key]


def site_kernels(scheme) -> tuple:
    """(leader's, follower's) `_site_ticks` with the site's exchange of the scheme (compiled
    without Numba's runtime, as the exchanges are), once per pair of laws."""
    return _each_site("ticks", _site_ticks, scheme, NO_RUNTIME, "EXCHANGE", exchanges(scheme))


def thread_kernels(scheme) -> tuple:
    """(leader's, follower's) `_site_thread` of the scheme, compiled without the GIL (each runs
    in a thread of its own), once per pair of laws."""
    return _each_site("threads", _site_thread, scheme, {**NO_RUNTIME, "nogil": True}, "TICKS", site_kernels(scheme))


def run_kernel(scheme):
    """The compiled run of a scheme in one thread (`_run` with its sites' ticks), once per pair of laws."""
    key = ("run", scheme.leader.law, scheme.follower.law)
    if key not in _kernels:
        leader, follower = site_kernels(scheme)
        _kernels[key] = specialize(_run, law_tag(scheme.leader.law, scheme.follower.law), NO_RUNTIME,
                                   LEADER_TICKS=leader, FOLLOWER_TICKS=follower)
    return _kernels[key]


# Two threads, one site each, when each site may run ahead of the other by MIN_LEAD ticks at least
# (a delay of MIN_LEAD periods at the least: Test B's is 200): below that, a site would wait for
# the other's next publishing (PUBLISH) again and again.
MIN_LEAD = 4 * PUBLISH
# Reads of the other's progress (~7 ns each here, ~70 µs in all) before a waiting thread sleeps in
# Python for NAP_S: long enough for the waits of a healthy run (the faster site waits ~20 µs for
# each of the other's publishings), short enough not to hold a core the other needs on a busy machine.
PATIENCE = 10_000
NAP_S = 5e-5


def default_threads() -> int:
    """`teleop simulate`'s threads: 2 where this process may use two CPUs or more and other work is
    not keeping them busy, else 1. The sites' threads need a CPU each at once: when they do not
    get them, each waits for the other, and one thread is faster."""
    return 2 if host.usable_cpus() >= 2 and not host.cpus_busy() else 1


def leads(earliest: tuple[np.ndarray, np.ndarray], period_ns: int, n_ticks: int) -> tuple[int, int]:
    """(leader's, follower's) smallest lead over the run: how many ticks past the other's each
    may always run (`_runnable`, before its cap at the run's end), at least 1."""
    out = []
    for first in earliest:
        done = np.arange(first.size - 1)
        runnable = (first[1:] + period_ns - 1) // period_ns
        out.append(int(np.min(runnable - done)) if done.size else n_ticks)
    return out[0], out[1]


def _run_in_threads(n_ticks: int, kernels: tuple, args: tuple, earliest: tuple, progress: np.ndarray) -> None:
    """The run with each site in a thread of its own (this one the leader's, `_site_thread`): each
    publishes its progress as it goes and runs whatever the other's allows. The results are
    `_run`'s, bit for bit: a site computes the same ticks from the same messages however the two
    threads interleave. A thread that fails stops the other at its next wait."""
    stop = threading.Event()

    def site(me: int) -> None:
        try:
            while not kernels[me](n_ticks, earliest[me], progress, PATIENCE, args[me]):
                if stop.is_set():
                    return
                time.sleep(NAP_S)
        except BaseException:
            stop.set()
            raise

    for k, first, a in zip(kernels, earliest, args):   # each found (or compiled) here first, by a call of
        k(0, first, progress, 0, a)                     # no ticks: no thread then waits on the other's
    concurrently([lambda: site(0), lambda: site(1)], 2, "teleop-follower-site")


@dataclass(frozen=True)
class Result:
    spec: system.RunSpec
    trajectory: dict[str, np.ndarray]
    metrics: dict[str, float]
    link_series: dict | None = None   # direction -> (send time, imposed, achieved delay) [s]: link.png


def forget_networks() -> None:
    """Drop what runs before decided and kept: the networks (teleop.runners.networks), the sine
    profiles' samplings (the bench times a run, and teleop compile records one, as a lone command
    meets it)."""
    networks.forget()
    profiles._sine_samples.cache_clear()


SIMULATE_RUN_ID = "simulate"   # a run's id unless its caller names one (only a rate limit reads it)
REPORTS = ("supervision", "link")   # the metrics that simulate(reports=False) leaves out


def simulate(rs: system.RunSpec, run_id: str = SIMULATE_RUN_ID, threads: int = 1, reports: bool = True) -> Result:
    """Run one scenario in-process; returns the aligned trajectory and the Figure 8 metrics (with
    `link`: per direction, what was imposed and how Assumption 3 holds). run_id: only the wire size
    of the messages, under a rate limit (a lockstep run with the same id imposes the same).
    threads=2: each site in a thread of its own where the delays let them run apart (MIN_LEAD),
    the same bits as one thread (a study's workers run one, each on a core of its own).
    reports=False: without the REPORTS metrics and the link's series (a study's run whose metrics
    need neither: ~4 % of a Test C run); the other metrics are the same."""
    L, F, link = system.leader(rs), system.follower(rs), system.link(rs)
    n = rs.n_ticks
    # Each site's state and FLNN weights, its cursor ([position in order, held, due]), its count of
    # reordered messages and of events, apart from the other site's (`apart`).
    cursor, count = np.array([0, -1, -1], np.int64), np.zeros(1, np.int64)
    x_m, c_m, cursor_m, reordered_m, n_events_m = apart(L.x0, L.c0, cursor, count, count)
    s_f, c_f, cursor_f, reordered_f, n_events_f = apart(F.s0, F.c0, cursor, count, count)
    # At least two rows, so that they are a column-major record whatever n (numpy calls a record of
    # one row C-contiguous too, and Numba would compile another run for it); n of them are used.
    rec_m = trajectory.records(max(n, 2), trajectory.width(rs.laws, "leader"))
    rec_f = trajectory.records(max(n, 2), trajectory.width(rs.laws, "follower"))
    net = networks.network(rs, link, run_id, threads)
    imposed, order = net.imposed, net.order
    events_m, events_f = np.zeros((MAX_EVENTS, 5)), np.zeros((MAX_EVENTS, 5))
    sv_m, sv_f = system.supervision(rs, "leader"), system.supervision(rs, "follower")
    # Row j of a site's messages is the body it sent at t_j (leader -> follower through d2,
    # follower -> leader through d1).
    msg_m, msg_f = np.empty((n + 1, BODY_WIDTH)), np.empty((n + 1, BODY_WIDTH))
    work_m, work_f = site_workspace(n, sv_m), site_workspace(n, sv_f)
    _start(x_m, L.site, s_f, F.site, link.hold_initial, work_m[0], work_f[0], msg_m, msg_f)
    sub, alive = rs.scenario.run.substeps, True
    leader = (rs.period_ns, sub, x_m, c_m, L.plant, L.site, L.control, L.operator_rows, sv_m, link.d1.compiled(),
              imposed["d1"].release_ns, order["d1"], imposed["d1"].unusable, msg_f, msg_m, alive, cursor_m,
              reordered_m, events_m, n_events_m, rec_m, *work_m)
    follower = (rs.period_ns, sub, s_f, c_f, F.plant, F.site, F.control, F.f_e_windows, sv_f, link.d2.compiled(),
                imposed["d2"].release_ns, order["d2"], imposed["d2"].unusable, msg_m, msg_f, alive, cursor_f,
                reordered_f, events_f, n_events_f, rec_f, *work_f)
    earliest = (net.earliest["d1"], net.earliest["d2"])
    progress = apart(np.zeros(max(PROGRESS) + 1, np.int64))[0]
    if threads >= 2 and min(leads(earliest, rs.period_ns, n)) >= MIN_LEAD:
        _run_in_threads(n, thread_kernels(rs.laws), (leader, follower), earliest, progress)
    else:
        run_kernel(rs.laws)(n, rs.period_ns, leader, follower, *earliest, progress)
    changes = int(n_events_m[0] + n_events_f[0])
    if changes > MAX_EVENTS:
        raise RuntimeError(f"the link changed state {changes} times, more than the {MAX_EVENTS} recorded")

    def run_metrics() -> tuple[dict, dict]:
        t = np.arange(n) * (rs.period_ns * 1e-9)
        traj = trajectory.assemble(rs.laws, t, rec_m[:n], rec_f[:n])
        # An events row is [t, site, from, to, reason]: its tail reads as sv.event's [_, from, to,
        # reason]; a site has one event a tick at most, so (t, site) orders them as the ticks made them.
        rows = np.concatenate([events_m[:n_events_m[0]], events_f[:n_events_f[0]]])
        evs = [sv.event(e[0], sv.SITES[int(e[1])], e[1:]) for e in rows[np.lexsort((rows[:, 1], rows[:, 0]))]]
        found = {**figure8(traj, rs.scenario.coupling.k_g),
                 **channel_metrics(traj, rs.scenario.coupling.k_g, rs.period_ns * 1e-9), "events": evs,
                 **task_metrics(traj, rs.scenario.task, rs.period_ns * 1e-9)}
        if reports:
            found["supervision"] = supervision_metrics(traj, rs.period_ns * 1e-9, truth_known=True)
        return traj, found

    def link_reports() -> dict:
        return {d: net.report(rs, link, d, int(count[0])) for d, count in (("d1", reordered_m), ("d2", reordered_f))}

    if not reports:
        traj, metrics = run_metrics()
        return Result(rs, traj, metrics)
    (traj, metrics), realised_by = concurrently([run_metrics, link_reports], threads)
    a3 = system.assumption3(rs, link)
    metrics["link"] = {d: {"assumption3": a3[d], "realised": realised_by[d][0]} for d in ("d1", "d2")}
    return Result(rs, traj, metrics, {d: realised_by[d][1] for d in realised_by})
