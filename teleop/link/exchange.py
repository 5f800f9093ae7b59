"""One exchange tick of a site, after its receive: the one compiled call per tick that the
in-process runner and the networked site processes both make.

    note each newly delivered sample  (teleop/link/supervision.py: note_sample)
    supervise the link                (supervise: what the controller uses, adapt or freeze)
    record the state at t_j           (row[0:state width])
    integrate to t_{j+1}              (leader_tick: (1) and the scheme's leader law, e.g. (14), (29);
                                       follower_tick: (2)-(6), (12) and its follower law, e.g. (15), (30))
    record the link                   (record_link: imposed delay, sample age, link state, used, due)
    the next message body             (outgoing: the state at t_{j+1}, sent at the next tick)

Why one call: a call from Python has a fixed cost (a networked site calls the exchange compiled
for its arguments' types directly, teleop.kernels.jit.direct: ~1 µs a tick, where Numba's dispatch
typed each of its 27 arguments, 4 µs more), and a tick once made seven; this makes one. The runner calls the same functions, so a
lockstep run equals `teleop simulate` to the bit, and with the same argument types (a row of a
column-major record, `teleop.results.trajectory.records`; `alive` a bool), so one compiled exchange
serves both: a launch after a run loads it instead of compiling it again. A control scheme (teleop/schemes) is compiled
into the site's tick (`exchanges`): no per-tick Python, whatever the scheme.

arrived (K, ARRIVED_WIDTH): rows [seq, sample time t (s), body (teleop/kernels/body.py)], the
first n_arrived of them delivered since the last tick, oldest first; the newest becomes `held`
(the paper's delayed sample). ev (4,) receives the link-state event of this tick (ev[0] = 0:
none). Returns whether adaptation ran.

Channel energy (every scheme; the two-port passivity observer of Ryu, Kim, Hannaford 2004 and
Ryu, Artigas, Preusche 2010, in its distributed form): each site's port has a flow and an effort
(leader: k_g q_m and the channel's force f_ch_m; follower: the command v_ch_s and its force
f_ch_s, as the laws used them). Per tick, the power into the channel at the port, P, adds
period·max(P, 0) to the site's energy in and period·max(−P, 0) to its energy out (chan =
[E_in, E_out]); the body carries E_in. A site observes W = E_in of the other site (as it
arrives) − its own E_out: the energy that entered at the far port and reached this one, minus
what left here; W < 0 means the channel has generated energy. W is recorded (E_obs1 at the
leader, E_obs2 at the follower) and given to the law as remote[OBSERVED].
"""

import re

from follower_site import site as fsite
from leader_site import site as lsite
from netem.profiles import delay_at
from teleop.kernels.body import BODY_WIDTH, ENERGY, FORCE, OBSERVED, WAVE
from teleop.kernels.jit import NO_RUNTIME, kernel, specialize
from teleop.link import supervision as sv

ARRIVED_WIDTH = 2 + BODY_WIDTH
CHAN_WIDTH = 2   # [energy in, energy out] at the site's port [J]


@kernel
def tick_time(j, period_ns):
    """t_j in seconds, computed the same way by every process."""
    return (j * period_ns) * 1e-9


@kernel
def _receive(arrived, n_arrived, held, sup, kf, par, t0):
    for k in range(n_arrived):
        for i in range(BODY_WIDTH):
            held[i] = arrived[k, 2 + i]
        sv.note_sample(sup, kf, par, int(arrived[k, 0]), arrived[k, 1], t0, held)


def _site_exchange(arrived, n_arrived, held, state, c, pp, sp, lp, windows, par, sup, kf, chan, t0, h, n_sub,
                   alive, dcode, dparams, dkt, dkd, age, due, used, ev, row, out):
    """A site's tick j: row = [state, the site's log and its law's signals, link fields], out = its
    next message body. The site's functions (TICK with the scheme's law bound, OWN_MOTION,
    OUTGOING, FALLBACK: what its plant does while the link is down) and widths are bound by
    `specialize` (see `exchanges`). used (REMOTE_WIDTH,): what the law gets (body.py)."""
    _receive(arrived, n_arrived, held, sup, kf, par, t0)
    adapt = sv.supervise(sup, kf, par, t0, held, OWN_MOTION(state, sp), alive, used, ev)
    for i in range(WAVE, OBSERVED):                # the scheme's fields as they arrived
        used[i] = held[i]
    observed = held[ENERGY] - chan[1]              # W: the far port's energy in, less this one's out
    used[OBSERVED] = observed
    for i in range(STATE_WIDTH):
        row[i] = state[i]
    log = row[STATE_WIDTH:STATE_WIDTH + LOG_WIDTH]
    TICK(state, c, used, t0, h, n_sub, pp, sp, lp, windows, adapt, FALLBACK(sup, par), log)
    at = STATE_WIDTH + LOG_WIDTH
    sv.record_link(row, at, delay_at(dcode, dparams, dkt, dkd, t0), age, sup, used, due)
    row[at + LINK_WIDTH] = observed
    power, wave, force = PORT(row[0:STATE_WIDTH], sp, log)
    period = h * n_sub
    if power > 0.0:
        chan[0] += period * power
    else:
        chan[1] -= period * power
    OUTGOING(state, sp, out)
    out[WAVE], out[WAVE + 1] = wave
    out[FORCE], out[FORCE + 1] = force
    out[ENERGY] = chan[0]
    return adapt


def law_tag(*laws) -> str:
    """A name for compiled code specialized to these laws: schemes sharing laws share the code."""
    return "__".join(re.sub(r"\W", "_", f"{law.py_func.__module__}_{law.py_func.__name__}") for law in laws)


# The exchanges are compiled without Numba's runtime (jit.NO_RUNTIME): a tick cannot allocate,
# and its copies are element loops.
_compiled: dict = {}
_ticks: dict = {}


def ticks(scheme):
    """(leader_tick, follower_tick) with the scheme's laws bound (leader_site/site.py,
    follower_site/site.py), inlined into the exchanges; callable on their own too."""
    key = (scheme.leader.law, scheme.follower.law)
    if key not in _ticks:
        inline = {"inline": "always"}
        _ticks[key] = (specialize(lsite.leader_tick, law_tag(scheme.leader.law), inline, LAW=scheme.leader.law),
                       specialize(fsite.follower_tick, law_tag(scheme.follower.law), inline, LAW=scheme.follower.law))
    return _ticks[key]


def exchanges(scheme):
    """(leader_exchange, follower_exchange) of a scheme (teleop.schemes.Scheme): `_site_exchange`
    with the site's tick, the tick with the scheme's law. Compiled once per pair of laws (and
    cached on disk like every kernel)."""
    key = (scheme.leader.law, scheme.follower.law)
    if key not in _compiled:
        l_tick, f_tick = ticks(scheme)
        # The leader holds the device with extra damping while the link is down; the follower brakes.
        leader = specialize(_site_exchange, "leader_" + law_tag(scheme.leader.law), NO_RUNTIME, TICK=l_tick,
                            OWN_MOTION=lsite.own_motion, OUTGOING=lsite.outgoing, PORT=lsite.port,
                            FALLBACK=sv.device_damping, LINK_WIDTH=sv.LINK_COLUMNS,
                            STATE_WIDTH=lsite.STATE_WIDTH, LOG_WIDTH=lsite.LOG_WIDTH + scheme.leader.width)
        follower = specialize(_site_exchange, "follower_" + law_tag(scheme.follower.law), NO_RUNTIME, TICK=f_tick,
                              OWN_MOTION=fsite.own_motion, OUTGOING=fsite.outgoing, PORT=fsite.port,
                              FALLBACK=sv.brake_gain, LINK_WIDTH=sv.LINK_COLUMNS,
                              STATE_WIDTH=fsite.STATE_WIDTH, LOG_WIDTH=fsite.LOG_WIDTH + scheme.follower.width)
        _compiled[key] = leader, follower
    return _compiled[key]
