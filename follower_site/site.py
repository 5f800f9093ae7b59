"""The follower site step: plant (2)-(6), the observer (12) and a control scheme's follower law over
one exchange period.

The in-process runner and the networked follower process both call `follower_tick`, a template
whose global LAW a scheme binds (teleop/link/exchange.py), as leader_site/site.py's.

State s = [x, y, φ, v, ω, v_y, z_s1, z_s2]; the law's own state c (1-D, the scheme's size). The
remote sample is what the follower holds of the leader: [q_m, q̇_m](t − d2) (and the scheme's
extra fields), zero before the first sample arrives. z_s is the site's, every scheme's
measurement of the body velocity: a first-order low-pass (12) of v_s, ż_s its rate.

Integration: linearly implicit Euler at the fine step h. Through ż_s = (v_s − z_s)/γ the
control damping is (K_s α_s + Λ_s⁻¹)/γ, about 4700 N s/m in Test B at s6, a yaw pole near
−7000 1/s; each body velocity therefore solves (M + h D) Δv = h · force with D the diagonal of
the control and friction slopes (the law returns its part). Pose and observer use explicit steps
(their poles are slow).
"""

from typing import NamedTuple

from follower_site import contact
from follower_site import controller as ctl
from follower_site import skid_steer as plant
from follower_site.contact import ContactParams
from teleop.kernels.body import BODY_WIDTH
from teleop.kernels.jit import kernel
from teleop.kernels.signals import window_value

STATE_WIDTH = 8
Z_S = 6   # s[Z_S], s[Z_S + 1]: the observer state z_s of (12), after the plant's [x, y, φ, v, ω, v_y]
# Signals the site logs at the start of each tick (name, width); the scheme's signals follow.
# v_ch_s, f_ch_s: the flow (velocity command) the channel delivers at the follower's port and
# the force the follower's law exerts through it, as the law used them; wave_s: the wave it sends.
# f_e, f_ey: the environment's force and moment of (4) and its lateral force of (6), the scripted
# windows plus the contact (follower_site/contact.py); f_n, n_c: the contact's normal force [N]
# and the unit normal toward the obstacle pressing hardest (zeros without contact).
LOG_FIELDS = (("u_s", 2), ("f_e", 2), ("zdot_s", 2), ("mu_c", 1), ("mu_v", 1), ("v_ch_s", 2), ("f_ch_s", 2),
              ("wave_s", 2), ("f_ey", 1), ("f_n", 1), ("n_c", 2))
LOG_WIDTH = sum(w for _, w in LOG_FIELDS)


class FollowerSiteParams(NamedTuple):
    gamma_s: float        # s       observer time constant γ of (12)
    k_g: float            # (m/s)/rad  leader position → follower velocity scale
    contact: ContactParams = ContactParams()   # the course's obstacles (none: no contact force)


def follower_tick(s, c, remote, t0, h, n_sub, pp, sp, lp, f_e_windows, adapt, brake, log):
    """Advance the follower by n_sub fine steps of h seconds from time t0.

    s (8,) and the law's state c are updated in place; remote: what the law gets of the leader;
    sp: FollowerSiteParams; lp: the law's parameters; adapt: False freezes the law's learning;
    log (LOG_WIDTH + the law's signals) receives the signals at t0. brake [1/s]: 0 normally;
    during a safe stop (teleop/link/supervision.py) the gain of the braking law that replaces
    the scheme's (follower_site/controller.py: braking_law); the law still runs (its signals
    show what it would command) but does not act.

    The law's contract (every scheme): LAW(lp, c, pp, s, z_s, ż_s, remote, t, h, adapt, signals,
    first) -> (u_s, D, v_ch, f_ch, wave), each a pair: its force and moment, the diagonal of
    −∂u_s/∂v_s, the command flow the channel delivered as the law tracked it and the force the
    law exerts through the channel's port (the port's flow and effort), and the wave variable
    to send (zeros if none), having updated c over the step h (its learning only if adapt) and,
    when first, written its signals. remote: see teleop/kernels/body.py.
    """
    signals = log[LOG_WIDTH:]
    # Vectors are pairs (tuples) here: no array is made, viewed or copied per fine step.
    for step in range(n_sub):
        t = t0 + step * h
        v_s = (s[plant.V], s[plant.OMEGA])
        z = (s[Z_S], s[Z_S + 1])
        zd = ctl.observer_rate(sp, v_s, z)                 # (12)
        u, dc, v_ch, f_ch, wave = LAW(lp, c, pp, s, z, zd, remote, t, h, adapt, signals, step == 0)
        if brake > 0.0:
            u = ctl.braking_law(sp, pp.m, pp.J, brake, (remote[0], remote[1]), (remote[2], remote[3]), v_s)
            dc = ctl.braking_damping(pp.m, pp.J, brake)
        f_w = window_value(f_e_windows, t)
        f_c, f_n, n_c = contact.contact_force(sp.contact, s[plant.X], s[plant.Y], s[plant.PHI], s[plant.V],
                                              s[plant.OMEGA], s[plant.V_Y])
        f_e = (f_w[0] + f_c[0], f_w[1] + f_c[1], pp.f_ey + f_c[2])   # (+ 0.0 without obstacles: the same bits)
        mu_c, mu_v = plant.terrain(pp, t)                  # Table 4
        acc, dg = plant.body_forces(pp, s, u, f_e, mu_c, mu_v)  # (4)-(6)
        if step == 0:
            log[0], log[1] = u
            log[2], log[3] = f_e[0], f_e[1]
            log[4], log[5] = zd
            log[6] = mu_c
            log[7] = mu_v
            log[8], log[9] = v_ch
            log[10], log[11] = f_ch
            log[12], log[13] = wave
            log[14] = f_e[2]
            log[15] = f_n
            log[16], log[17] = n_c
        dv = h * acc[0] / (pp.m + h * (dc[0] + dg[0]))
        dw = h * acc[1] / (pp.J + h * (dc[1] + dg[1]))
        dvy = h * acc[2] / (pp.m + h * dg[2])
        s[Z_S] += h * zd[0]
        s[Z_S + 1] += h * zd[1]
        s[plant.V] += dv
        s[plant.OMEGA] += dw
        s[plant.V_Y] += dvy
        plant.pose_step(s, h)                              # (2)-(3)


@kernel
def outgoing(s, sp, out):
    """The follower's state message body (teleop/kernels/body.py): [z_s, ż_s], ż_s by (12), the
    rest zero (the exchange fills in wave, force and energy)."""
    out[0], out[1] = s[Z_S], s[Z_S + 1]
    out[2], out[3] = ctl.observer_rate(sp, (s[plant.V], s[plant.OMEGA]), (s[Z_S], s[Z_S + 1]))
    for i in range(4, BODY_WIDTH):
        out[i] = 0.0


@kernel
def port(s, sp, log):
    """The follower's channel port this tick, from its log: (power into the channel [W], the wave
    to send, the force to send). Power = −f_ch · v_ch: what the channel delivers leaves it."""
    power = -(log[10] * log[8] + log[11] * log[9])
    return power, (log[12], log[13]), (log[10], log[11])


@kernel
def own_motion(s, sp):
    """What the robot does, in the units of its remote signal q_m: v_s / k_g. A safe stop ramps
    the reference down from here (teleop/link/supervision.py). Returned as a pair."""
    return s[plant.V] / sp.k_g, s[plant.OMEGA] / sp.k_g
