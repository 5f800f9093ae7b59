"""The in-process runner: both sites stepped in one process, exchanging samples as the network would.

Per exchange tick j (time t_j = j·period), exactly as the networked sites do it:
1. each site sends its state at t_j; the message is released at t_j + d(t_j), FIFO (netem.channel);
2. each site takes the latest message released by t_j (dropped ones never arrive); before the
   first, it holds zero (the empty delay line of SPEC §6) or the other's initial state;
3. each site integrates its plant and controller to t_{j+1} (leader_tick, follower_tick).
"""

from dataclasses import dataclass

import numpy as np
from numba import njit

from follower_site import site as fsite
from leader_site import site as lsite
from netem.channel import release_ns
from netem.profiles import delay_at
from teleop import system, trajectory
from teleop.metrics import figure8


@njit(cache=True)
def tick_time(j, period_ns):
    """t_j in seconds, computed the same way by every process."""
    return (j * period_ns) * 1e-9


@njit(cache=True)
def run_kernel(n_ticks, period_ns, n_sub,
               x_m, W_m, pp_m, pc_m, tau_h_w,
               s_f, W_s, pp_f, pc_f, f_e_w,
               p1, p2, drop1, drop2, hold_initial,
               rec_m, rec_f):
    h = period_ns * 1e-9 / n_sub
    lw = lsite.LOG_WIDTH
    fw = fsite.LOG_WIDTH
    msg_m = np.empty((n_ticks, 4))   # leader → follower, through d2
    msg_f = np.empty((n_ticks, 4))   # follower → leader, through d1
    rel_m = np.empty(n_ticks, np.int64)
    rel_f = np.empty(n_ticks, np.int64)
    remote_at_f = np.zeros(4)
    remote_at_l = np.zeros(4)
    if hold_initial:
        lsite.outgoing(x_m, remote_at_f)
        fsite.outgoing(s_f, pc_f, remote_at_l)
    held_m = -1
    held_f = -1
    next_m = 0
    next_f = 0
    prev_m = np.int64(-1)
    prev_f = np.int64(-1)
    log_m = np.empty(lw)
    log_f = np.empty(fw)
    for j in range(n_ticks):
        t_ns = j * period_ns
        t0 = tick_time(j, period_ns)
        lsite.outgoing(x_m, msg_m[j])
        fsite.outgoing(s_f, pc_f, msg_f[j])
        prev_m = release_ns(t_ns, p2[0], p2[1], p2[2], p2[3], prev_m)
        prev_f = release_ns(t_ns, p1[0], p1[1], p1[2], p1[3], prev_f)
        rel_m[j] = prev_m
        rel_f[j] = prev_f
        while next_m <= j and rel_m[next_m] <= t_ns:
            if not drop2[next_m]:
                held_m = next_m
            next_m += 1
        while next_f <= j and rel_f[next_f] <= t_ns:
            if not drop1[next_f]:
                held_f = next_f
            next_f += 1
        if held_m >= 0:
            remote_at_f[:] = msg_m[held_m]
        if held_f >= 0:
            remote_at_l[:] = msg_f[held_f]
        rec_m[j, 0:4] = x_m
        rec_f[j, 0:8] = s_f
        lsite.leader_tick(x_m, W_m, remote_at_l, t0, h, n_sub, pp_m, pc_m, tau_h_w, True, log_m)
        fsite.follower_tick(s_f, W_s, remote_at_f, t0, h, n_sub, pp_f, pc_f, f_e_w, True, log_f)
        rec_m[j, 4:4 + lw] = log_m
        rec_f[j, 8:8 + fw] = log_f
        rec_m[j, 4 + lw] = delay_at(p1[0], p1[1], p1[2], p1[3], t0)
        rec_f[j, 8 + fw] = delay_at(p2[0], p2[1], p2[2], p2[3], t0)
        rec_m[j, 5 + lw] = (t_ns - held_f * period_ns) * 1e-9 if held_f >= 0 else np.nan
        rec_f[j, 9 + fw] = (t_ns - held_m * period_ns) * 1e-9 if held_m >= 0 else np.nan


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
    no_drop = np.zeros(n, dtype=np.bool_)
    run_kernel(n, rs.period_ns, rs.scenario.run.substeps,
               x_m, W_m, L.plant, L.control, L.tau_h_windows,
               s_f, W_s, F.plant, F.control, F.f_e_windows,
               link.d1.compiled(), link.d2.compiled(), no_drop, no_drop, link.hold_initial,
               rec_m, rec_f)
    t = np.arange(n) * (rs.period_ns * 1e-9)
    traj = trajectory.assemble(t, rec_m, rec_f)
    return Result(rs, traj, figure8(traj, rs.scenario.coupling.k_g))
