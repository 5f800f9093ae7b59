"""One exchange tick of a site, after its receive: the one compiled call per tick that the
in-process runner and the networked site processes both make.

    note each newly delivered sample  (teleop/supervision.py: note_sample)
    supervise the link                (supervise: what the controller uses, adapt or freeze)
    record the state at t_j           (row[0:state width])
    integrate to t_{j+1}              (leader_tick: (1), (14), (29); follower_tick: (2)-(6), (12), (15), (30))
    record the link                   (record_link: imposed delay, sample age, link state, used, due)
    the next message body             (outgoing: the state at t_{j+1}, sent at the next tick)

Why one call: a networked site pays Numba's argument dispatch per call (about 3 µs per parameter
tuple), and per tick it made seven; this makes one. The runner calls the same functions, so a
lockstep run equals `teleop simulate` to the bit.

arrived (K, 6): rows [seq, sample time t (s), remote position (2), remote rate (2)], the first
n_arrived of them delivered since the last tick, oldest first; the newest becomes `held` (the
paper's delayed sample). ev (4,) receives the link-state event of this tick (ev[0] = 0: none).
Returns whether adaptation ran.
"""

from numba import njit

from follower_site import site as fsite
from leader_site import site as lsite
from netem.profiles import delay_at
from teleop import supervision as sv

ARRIVED_WIDTH = 6


@njit(cache=True)
def _receive(arrived, n_arrived, held, sup, kf, par, t0):
    for k in range(n_arrived):
        a = arrived[k]
        held[0:4] = a[2:6]
        sv.note_sample(sup, kf, par, int(a[0]), a[1], t0, held)


@njit(cache=True)
def leader_exchange(arrived, n_arrived, held, x, W_m, pp, pc, tau_h_windows, par, sup, kf, t0, h, n_sub, alive,
                    dcode, dparams, dkt, dkd, age, due, used, ev, row, out):
    """The leader's tick j: row = [x, leader log, link fields], out = its next message body."""
    _receive(arrived, n_arrived, held, sup, kf, par, t0)
    adapt = sv.supervise(sup, kf, par, t0, held, lsite.own_motion(x), alive, used, ev)
    row[0:4] = x
    lsite.leader_tick(x, W_m, used, t0, h, n_sub, pp, pc, tau_h_windows, adapt, sv.device_damping(sup, par),
                      row[4:4 + lsite.LOG_WIDTH])
    sv.record_link(row, 4 + lsite.LOG_WIDTH, delay_at(dcode, dparams, dkt, dkd, t0), age, sup, used, due)
    lsite.outgoing(x, out)
    return adapt


@njit(cache=True)
def follower_exchange(arrived, n_arrived, held, s, W_s, pp, pc, f_e_windows, par, sup, kf, t0, h, n_sub, alive,
                      dcode, dparams, dkt, dkd, age, due, used, ev, row, out):
    """The follower's tick j: row = [s, follower log, link fields], out = its next message body."""
    _receive(arrived, n_arrived, held, sup, kf, par, t0)
    adapt = sv.supervise(sup, kf, par, t0, held, fsite.own_motion(s, pc), alive, used, ev)
    row[0:fsite.STATE_WIDTH] = s
    fsite.follower_tick(s, W_s, used, t0, h, n_sub, pp, pc, f_e_windows, adapt, sv.brake_gain(sup, par),
                        row[fsite.STATE_WIDTH:fsite.STATE_WIDTH + fsite.LOG_WIDTH])
    sv.record_link(row, fsite.STATE_WIDTH + fsite.LOG_WIDTH, delay_at(dcode, dparams, dkt, dkd, t0), age, sup,
                   used, due)
    fsite.outgoing(s, pc, out)
    return adapt
