"""The in-process runner: both sites stepped in one process, exchanging samples as the network would.

Per exchange tick j (time t_j = j·period), exactly as the networked sites do it:
1. each site sends its state at t_j; the message is released at t_j + d(t_j), FIFO (netem.channel);
2. each site takes the latest message released by t_j (dropped ones never arrive); before the
   first, it holds zero (the empty delay line of SPEC §6) or the other's initial state;
3. each site integrates its plant and controller to t_{j+1}: one call of teleop.exchange (supervise,
   leader_tick or follower_tick, record), the same call a networked site makes.
"""

from dataclasses import dataclass

import numpy as np
from numba import njit

from follower_site import site as fsite
from leader_site import site as lsite
from netem.channel import release_ns
from netem.loss import STREAMS, loss_mask
from teleop import supervision as sv
from teleop import system, trajectory
from teleop.exchange import ARRIVED_WIDTH, follower_exchange, leader_exchange
from teleop.metrics import figure8, supervision_metrics


@njit(cache=True)
def tick_time(j, period_ns):
    """t_j in seconds, computed the same way by every process."""
    return (j * period_ns) * 1e-9


MAX_EVENTS = 4096


@njit(cache=True)
def _receive(j, period_ns, rel, drop, msgs, nxt, held, arrived):
    """Take every message released by t_j in order: the newest due (lost or not) and the newest
    delivered; the delivered ones are copied into arrived ([seq, t, body], grown if need be).
    Returns (next, held, due, number delivered, arrived)."""
    t_ns = j * period_ns
    due = nxt - 1
    n = 0
    while nxt <= j and rel[nxt] <= t_ns:
        due = nxt
        if not drop[nxt]:
            held = nxt
            if n == arrived.shape[0]:
                grown = np.empty((2 * n, arrived.shape[1]))
                grown[:n] = arrived
                arrived = grown
            arrived[n, 0] = nxt
            arrived[n, 1] = tick_time(nxt, period_ns)
            arrived[n, 2:6] = msgs[nxt]
            n += 1
        nxt += 1
    return nxt, held, due, n, arrived


@njit(cache=True)
def _event(events, n_events, t, site, ev):
    if ev[0] != 0.0:
        k = n_events[0]
        if k < events.shape[0]:
            events[k, 0], events[k, 1], events[k, 2], events[k, 3], events[k, 4] = t, site, ev[1], ev[2], ev[3]
        n_events[0] = k + 1


@njit(cache=True)
def run_kernel(n_ticks, period_ns, n_sub,
               x_m, W_m, pp_m, pc_m, tau_h_w, sv_m,
               s_f, W_s, pp_f, pc_f, f_e_w, sv_f,
               p1, p2, drop1, drop2, hold_initial,
               rec_m, rec_f, events, n_events):
    h = period_ns * 1e-9 / n_sub
    msg_m = np.empty((n_ticks + 1, 4))   # leader → follower, through d2 (row j: the body sent at t_j)
    msg_f = np.empty((n_ticks + 1, 4))   # follower → leader, through d1
    rel_m = np.empty(n_ticks, np.int64)
    rel_f = np.empty(n_ticks, np.int64)
    remote_at_f = np.zeros(4)
    remote_at_l = np.zeros(4)
    if hold_initial:
        lsite.outgoing(x_m, remote_at_f)
        fsite.outgoing(s_f, pc_f, remote_at_l)
    lsite.outgoing(x_m, msg_m[0])
    fsite.outgoing(s_f, pc_f, msg_f[0])
    sup_m, kf_m = sv.new_state(sv_m)
    sup_f, kf_f = sv.new_state(sv_f)
    arrived_m = np.empty((64, ARRIVED_WIDTH))   # what the follower receives
    arrived_f = np.empty((64, ARRIVED_WIDTH))   # what the leader receives
    used_m = np.empty(4)
    used_f = np.empty(4)
    ev = np.zeros(4)
    held_m = -1
    held_f = -1
    next_m = 0
    next_f = 0
    prev_m = np.int64(-1)
    prev_f = np.int64(-1)
    for j in range(n_ticks):
        t_ns = j * period_ns
        t0 = tick_time(j, period_ns)
        prev_m = release_ns(t_ns, p2[0], p2[1], p2[2], p2[3], prev_m)
        prev_f = release_ns(t_ns, p1[0], p1[1], p1[2], p1[3], prev_f)
        rel_m[j] = prev_m
        rel_f[j] = prev_f
        next_m, held_m, due_m, n_m, arrived_m = _receive(j, period_ns, rel_m, drop2, msg_m, next_m, held_m, arrived_m)
        next_f, held_f, due_f, n_f, arrived_f = _receive(j, period_ns, rel_f, drop1, msg_f, next_f, held_f, arrived_f)
        age_f = (t_ns - held_f * period_ns) * 1e-9 if held_f >= 0 else np.nan
        age_m = (t_ns - held_m * period_ns) * 1e-9 if held_m >= 0 else np.nan
        leader_exchange(arrived_f, n_f, remote_at_l, x_m, W_m, pp_m, pc_m, tau_h_w, sv_m, sup_m, kf_m, t0, h, n_sub,
                        True, p1[0], p1[1], p1[2], p1[3], age_f, float(due_f), used_m, ev, rec_m[j], msg_m[j + 1])
        _event(events, n_events, t0, 0, ev)
        follower_exchange(arrived_m, n_m, remote_at_f, s_f, W_s, pp_f, pc_f, f_e_w, sv_f, sup_f, kf_f, t0, h, n_sub,
                          True, p2[0], p2[1], p2[2], p2[3], age_m, float(due_m), used_f, ev, rec_f[j], msg_f[j + 1])
        _event(events, n_events, t0, 1, ev)


@dataclass(frozen=True)
class Result:
    spec: system.RunSpec
    trajectory: dict[str, np.ndarray]
    metrics: dict[str, float]


def simulate(rs: system.RunSpec) -> Result:
    """Run one scenario in-process; returns the aligned trajectory and the Figure 8 metrics."""
    L, F, link = system.leader(rs), system.follower(rs), system.link(rs)
    W_m, W_s = system.weights(rs)
    n = rs.n_ticks
    x_m, s_f = L.x0.copy(), F.s0.copy()
    rec_m = np.empty((n, trajectory.LEADER_WIDTH))
    rec_f = np.empty((n, trajectory.FOLLOWER_WIDTH))
    drops = {}
    for d in ("d1", "d2"):
        code, params, windows = link.loss(d).compiled()
        drops[d] = loss_mask(code, params, link.seed, STREAMS[d], windows, n, rs.period_ns)
    events = np.zeros((MAX_EVENTS, 5))
    n_events = np.zeros(1, np.int64)
    run_kernel(n, rs.period_ns, rs.scenario.run.substeps,
               x_m, W_m, L.plant, L.control, L.tau_h_windows, system.supervision(rs, "leader"),
               s_f, W_s, F.plant, F.control, F.f_e_windows, system.supervision(rs, "follower"),
               link.d1.compiled(), link.d2.compiled(), drops["d1"], drops["d2"], link.hold_initial,
               rec_m, rec_f, events, n_events)
    if n_events[0] > MAX_EVENTS:
        raise RuntimeError(f"the link changed state {n_events[0]} times, more than the {MAX_EVENTS} recorded")
    t = np.arange(n) * (rs.period_ns * 1e-9)
    traj = trajectory.assemble(t, rec_m, rec_f)
    # An events row is [t, site, from, to, reason]: its tail reads as sv.event's [_, from, to, reason].
    evs = [sv.event(e[0], sv.SITES[int(e[1])], e[1:]) for e in events[:n_events[0]]]
    metrics = {**figure8(traj, rs.scenario.coupling.k_g), "events": evs,
               "supervision": supervision_metrics(traj, rs.period_ns * 1e-9, truth_known=True)}
    return Result(rs, traj, metrics)
