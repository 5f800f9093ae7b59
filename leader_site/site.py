"""The leader site step: plant (1) and a control scheme's leader law integrated over one exchange period.

One call of `leader_tick` is what a leader does between two network exchanges. The in-process
runner and the networked leader process both call it, so they compute the same numbers. The
control law is the scheme's (teleop/schemes: the paper's (14), (29) in leader_site/controller.py,
P+d, wave variables, TDPA, or a third party's): `leader_tick` is a template whose global LAW a
scheme binds (teleop.kernels.jit.specialize, done in teleop/link/exchange.py).

State x = [q1, q2, q̇1, q̇2] (rad, rad/s); the law's own state c (1-D, the scheme's size). The
remote sample is what the leader holds of the follower: [z_s, ż_s](t − d1) and the scheme's
extra fields (teleop/link/exchange.py BODY_FIELDS), zero before the first sample arrives.

Integration: linearly implicit Euler at the fine step h. The controller's damping, Λ_m⁻¹ and the
friction make the joint-2 pole reach −D/θ4 ≈ −3000 1/s (SPEC §7), so the velocity update solves
    (M + h D) Δq̇ = h (τ_m + τ_h − C q̇ − g − F(q̇)),   D = −∂(τ_m + τ_h − F)/∂q̇ (diagonal)
which is stable at any h and first-order accurate; positions then use the new velocity. The law
returns τ_m and its part of D; the operator's arm its own (zero for the script's torque windows).
"""

from typing import NamedTuple

from leader_site import manipulator as plant
from teleop.kernels.body import BODY_WIDTH
from teleop.kernels.jit import kernel
from teleop.kernels.signals import held_value, window_value
from teleop.operator import pilot
from teleop.operator.hand import HandParams, hand_torque
from teleop.operator.pilot import PilotParams

STATE_WIDTH = 4
# Signals the site logs at the start of each tick, in this order (name, width); the scheme's
# signals (its SiteLaw.signals) follow them. f_ch_m: the force the channel applies at the
# leader's port, in the follower's units (N, N m), as the law used it; wave_m: the wave it sends.
LOG_FIELDS = (("tau_m", 2), ("tau_h", 2), ("f_ch_m", 2), ("wave_m", 2))
LOG_WIDTH = sum(w for _, w in LOG_FIELDS)


class LeaderSiteParams(NamedTuple):
    k_g: float            # (m/s)/rad  leader position → follower velocity scale
    # τ_h from the operator's arm (teleop/operator/hand.py) pulling toward q_d, the input rows'
    # value, when hand_live; from the input rows (the script's windows) themselves otherwise.
    hand: HandParams = HandParams((0.0, 0.0), (0.0, 0.0), 0.0)
    hand_live: bool = False
    # q_d from the course pilot (teleop/operator/pilot.py) instead of the input rows, when piloted.
    piloted: bool = False
    pilot: PilotParams = PilotParams()


def leader_tick(x, c, remote, t0, h, n_sub, pp, sp, lp, operator_rows, adapt, hold_damping, log):
    """Advance the leader by n_sub fine steps of h seconds from time t0.

    operator_rows (n, 4) [t_start, t_end, v1, v2]: the script's τ_h windows [N m], or, when
    sp.hand_live, the intended position q_d [rad] as disjoint sorted rows (a live source rewrites
    its one row each tick; a replay holds one per recorded tick); unused when sp.piloted: the
    course pilot makes q_d once per tick from remote (teleop/operator/pilot.py).

    x (4,) and the law's state c are updated in place; remote: what the law gets of the follower;
    sp: LeaderSiteParams; lp: the law's parameters; adapt: False freezes the law's learning (no
    learning from predicted data); hold_damping [N m s/rad]: extra damping −b q̇_m on the device
    while the link is down (0 otherwise; teleop/link/supervision.py); log (LOG_WIDTH + the law's
    signals) receives the signals at t0.

    The law's contract (every scheme): LAW(lp, c, q, q̇, remote, t, h, adapt, signals, first) ->
    (τ_m, D, f_ch, wave), each a pair: its torque, the diagonal of −∂τ_m/∂q̇ (for the implicit
    step), the force the channel applies at the leader's port (follower units: the port's effort,
    its flow being k_g q_m) and the wave variable to send (zeros if none), having updated c over
    the step h (its learning only if adapt) and, when first, written its signals. remote: see
    teleop/kernels/body.py.
    """
    signals = log[LOG_WIDTH:]
    q_d = (0.0, 0.0)
    if sp.piloted:
        q_d = pilot.intent(sp.pilot, remote, h * n_sub)
    # Vectors of R² are pairs (tuples) here: no array is made, viewed or copied per fine step.
    for step in range(n_sub):
        t = t0 + step * h
        q = (x[0], x[1])
        qd = (x[2], x[3])
        tau, dc, f_ch, wave = LAW(lp, c, q, qd, remote, t, h, adapt, signals, step == 0)
        tau = (tau[0] - hold_damping * qd[0], tau[1] - hold_damping * qd[1])
        if sp.piloted:
            tau_h, dh = hand_torque(sp.hand, q_d, q, qd)
        elif sp.hand_live:
            tau_h, dh = hand_torque(sp.hand, held_value(operator_rows, t), q, qd)
        else:
            tau_h, dh = window_value(operator_rows, t), (0.0, 0.0)
        M11, M12, M22 = plant.inertia_matrix(pp, q)        # (36)
        C = plant.coriolis_matrix(pp, q, qd)               # (37)
        g = plant.gravity_torque(pp, q)                    # (38)
        f, df = plant.friction_torque(pp, qd)
        rhs0 = tau[0] + tau_h[0] - (C[0][0] * qd[0] + C[0][1] * qd[1]) - g[0] - f[0]  # (1)
        rhs1 = tau[1] + tau_h[1] - (C[1][0] * qd[0] + C[1][1] * qd[1]) - g[1] - f[1]
        if step == 0:
            log[0], log[1] = tau
            log[2], log[3] = tau_h
            log[4], log[5] = f_ch
            log[6], log[7] = wave
        a00 = M11 + h * (dc[0] + df[0] + hold_damping + dh[0])
        a11 = M22 + h * (dc[1] + df[1] + hold_damping + dh[1])
        a01 = M12
        det = a00 * a11 - a01 * a01
        dq0 = h * (a11 * rhs0 - a01 * rhs1) / det
        dq1 = h * (a00 * rhs1 - a01 * rhs0) / det
        x[2] += dq0
        x[3] += dq1
        x[0] += h * x[2]
        x[1] += h * x[3]


@kernel
def outgoing(x, sp, out):
    """The leader's state message body (teleop/kernels/body.py): [q_m, q̇_m], the rest zero (the
    exchange fills in wave and energy)."""
    for i in range(4):
        out[i] = x[i]
    for i in range(4, BODY_WIDTH):
        out[i] = 0.0


@kernel
def port(x, sp, log):
    """The leader's channel port this tick, from its state and log: (power into the channel [W],
    the wave to send, the force to send). Power = f_ch · k_g q_m (the port's effort and flow)."""
    power = (log[4] * x[0] + log[5] * x[1]) * sp.k_g
    return power, (log[6], log[7]), (0.0, 0.0)


@kernel
def own_motion(x, sp):
    """The leader's motion in the units of its remote signal z_s, for the link supervisor (whose
    leader-side stop holds the device where it is, so this only fills the slot): k_g-free q̇_m,
    returned as a pair."""
    return x[2], x[3]
