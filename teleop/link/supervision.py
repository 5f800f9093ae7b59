"""Link supervision at each site: the monitor, the Kalman bridge and the safe stop.

The paper's conclusion (§5): "for brief communication dropouts, a local estimator such as a
Kalman filter can be employed to temporarily reconstruct the missing information. However, if
the communication loss exceeds a predefined safety threshold, the robot is programmed to stop
its motion and alert the human operator." Both sites run this module, in the in-process runner
and in the networked processes alike, so a lockstep run and `teleop simulate` agree to the bit.

Monitor (one state machine for both sites), driven by the silence s = t − (arrival of the newest
valid remote sample), by the remote's liveliness, and counting sequence gaps:
    ok         → bridging    s > bridge_after                      (silence)
    ok|bridging → safe_stop  s > stop_after (timeout) or remote process gone (remote_gone)
    bridging   → ok          a fresh sample                        (fresh)
    safe_stop  → recovering  the link healthy for recover_after, remote alive, and the stop
                             completed (fresh); healthy = a fresh sample that is itself recent
                             (age ≤ the inbound bound T + stop_after), so the backlog a frozen
                             link releases in one burst does not count, and any unhealthy tick
                             restarts the count (hysteresis: one dropout, one safe stop)
    recovering → safe_stop   s > stop_after or remote gone         (timeout | remote_gone)
    recovering → ok          resume_after after recovering began, the reference caught up and
                             the newest sample fresh                (healthy)
Before the first sample the silence counts from the inbound bound T (Assumption 3: the first
sample is due by then), and there is nothing to bridge: ok goes straight to safe_stop.

What the controller gets as the remote signal y = [position(2), rate(2)]:
- ok: the newest delayed sample, exactly as in the paper (so a clean link changes nothing);
- bridging: the Kalman prediction of the sample this tick would have held, i.e. at the newest
  sample's time plus the silence (the delay is taken as it last was); adaptation (29)/(30) frozen;
- safe_stop: a reference that moves toward its stop target at a bounded rate: the follower's
  starts from the robot's own velocity v_s (not from the stale command) and ramps to zero, and a
  braking law tracks it (follower_site/site.py: the teleoperation gains are far too soft to
  decelerate 31 kg at a stated rate), so the robot decelerates at decel_v, decel_w; the leader's is held where it was, with extra damping on
  the device. With a person's hands at the leader (a live source or its replay), the leader's
  reference instead ramps from where it was to rest at the same rate, as the stopped robot does:
  the device is pulled back to neutral during the stop, so the robot does not drive off again on
  the device's offset when the link returns (it stays at rest until the operator re-engages:
  teleop/operator/safety.py). A stop, once begun, is completed before recovery. Adaptation frozen;
- recovering: the same bounded-rate reference, now moving toward the live delayed sample, so the
  commanded velocity k_g q_m never jumps; back to ok once it has caught up and the link has been
  healthy for resume_after. Adaptation stays frozen until ok.

Kalman estimator: per component of the remote position, a constant-acceleration model
[p, ṗ, p̈] with white jerk of spectral density q, measured in p and ṗ (the remote sends both),
updated with each sample at the sample's own timestamp and predicted to the time wanted.
"""

from typing import NamedTuple

import numpy as np

from teleop.kernels.jit import kernel

OK, BRIDGING, SAFE_STOP, RECOVERING = 0, 1, 2, 3
STATES = ("ok", "bridging", "safe_stop", "recovering")
SILENCE, TIMEOUT, REMOTE_GONE, FRESH, HEALTHY = 0, 1, 2, 3, 4
REASONS = ("silence", "timeout", "remote_gone", "fresh", "healthy")

# Fields of the supervisor's state vector.
SITES = ("leader", "follower")
# [state, entered at, newest arrival, its sample time, reference (2), lost, last seq, stops, stopped,
#  healthy since (NaN: not healthy now)]
_STATE, _ENTERED, _ARRIVAL, _HELD_T, _REF, _LOST, _LAST_SEQ, _STOPS, _STOPPED, _HEALTHY_SINCE = (
    0, 1, 2, 3, 4, 6, 7, 8, 9, 10)
SUP_WIDTH = 11
KF_WIDTH = 2 * 3 + 2 * 9 + 2   # x (2, 3), P (2, 3, 3), [t, initialised]
_KF_T, _KF_INIT = 24, 25       # the time of the estimate; 1 once the first sample is in


class SupervisionParams(NamedTuple):
    bridge_after: float   # s
    stop_after: float     # s
    resume_after: float   # s
    recover_after: float  # s   healthy this long in safe_stop before recovering begins
    rate: np.ndarray      # (2,) bound on the reference's rate, in the remote position's units per s
    stop_to_zero: float   # 1: the stop target is zero (follower); 0: hold where it is (leader)
    stop_from_own: float  # 1: the stop's reference starts from the site's own motion (follower); 0: from the signal
    hold_damping: float   # N m s/rad extra damping at the leader while the link is down
    brake_gain: float     # 1/s the follower's braking law during a safe stop (0 at the leader)
    jerk: float           # white-jerk spectral density of the Kalman model
    sigma_pos: float      # measurement noise std of the position part
    sigma_vel: float      # ... of the rate part
    period: float         # s exchange period
    first_due: float      # s before the first sample, silence counts from here (the bound T)


@kernel
def new_state(par):
    """(sup, kf): the supervisor's and the estimator's state vectors, at the start of a run."""
    sup = np.zeros(SUP_WIDTH)
    sup[_ARRIVAL] = par.first_due
    sup[_HELD_T] = np.nan
    sup[_LAST_SEQ] = -1.0
    sup[_HEALTHY_SINCE] = np.nan
    return sup, np.zeros(KF_WIDTH)


# Where the estimator's parts sit in its state vector: x_i = [p, ṗ, p̈] of axis i at 3 i, its P_i
# (3, 3, row-major) at 6 + 9 i, then [t, initialised].
@kernel(inline="always")
def _kf_x(i):
    return 3 * i


@kernel(inline="always")
def _kf_P(i):
    return 6 + 9 * i


@kernel(inline="always")
def _kf_predict(kf, i, dt, q):
    """x ← F x, P ← F P Fᵀ + Q for axis i over dt (constant acceleration, white jerk q), with
    F = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]]. Written out: no temporaries (it runs per sample)."""
    x, P = _kf_x(i), _kf_P(i)
    h = 0.5 * dt * dt
    kf[x] = kf[x] + dt * kf[x + 1] + h * kf[x + 2]
    kf[x + 1] = kf[x + 1] + dt * kf[x + 2]
    p00, p01, p02, p11, p12, p22 = kf[P], kf[P + 1], kf[P + 2], kf[P + 4], kf[P + 5], kf[P + 8]
    # Rows of F P.
    a0, a1, a2 = p00 + dt * p01 + h * p02, p01 + dt * p11 + h * p12, p02 + dt * p12 + h * p22
    b0, b1, b2 = p01 + dt * p02, p11 + dt * p12, p12 + dt * p22
    d2, d3 = dt * dt, dt * dt * dt
    kf[P] = a0 + dt * a1 + h * a2 + q * d3 * d2 / 20.0                  # P[0, 0]
    kf[P + 1] = kf[P + 3] = a1 + dt * a2 + q * d2 * d2 / 8.0            # P[0, 1] = P[1, 0]
    kf[P + 2] = kf[P + 6] = a2 + q * d3 / 6.0                           # P[0, 2] = P[2, 0]
    kf[P + 4] = b1 + dt * b2 + q * d3 / 3.0                             # P[1, 1]
    kf[P + 5] = kf[P + 7] = b2 + q * d2 / 2.0                           # P[1, 2] = P[2, 1]
    kf[P + 8] = p22 + q * dt                                            # P[2, 2]


@kernel(inline="always")
def kalman_update(kf, par, t_sample, sample):
    """Fold one remote sample [p(2), ṗ(2)] taken at t_sample into the estimate."""
    rp, rv = par.sigma_pos * par.sigma_pos, par.sigma_vel * par.sigma_vel
    if kf[_KF_T] == 0.0:
        for i in range(2):
            x, P = _kf_x(i), _kf_P(i)
            kf[x], kf[x + 1], kf[x + 2] = sample[i], sample[2 + i], 0.0
            for k in range(9):
                kf[P + k] = 0.0
            kf[P], kf[P + 4], kf[P + 8] = rp, rv, 1e3
        kf[_KF_T], kf[_KF_INIT] = t_sample, 1.0
        return
    dt = t_sample - kf[_KF_T]
    for i in range(2):
        x, P = _kf_x(i), _kf_P(i)
        _kf_predict(kf, i, dt, par.jerk)
        # Measurement z = [p, ṗ] = H x, H = [[1, 0, 0], [0, 1, 0]]: S = H P Hᵀ + R, K = P Hᵀ S⁻¹.
        y0, y1 = sample[i] - kf[x], sample[2 + i] - kf[x + 1]
        s00, s01, s11 = kf[P] + rp, kf[P + 1], kf[P + 4] + rv
        det = s00 * s11 - s01 * s01
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        r0 = (kf[P], kf[P + 1], kf[P + 2])       # rows 0 and 1 of P before the update
        r1 = (kf[P + 3], kf[P + 4], kf[P + 5])
        for r in range(3):
            k0 = kf[P + 3 * r] * i00 + kf[P + 3 * r + 1] * i01
            k1 = kf[P + 3 * r] * i01 + kf[P + 3 * r + 1] * i11
            kf[x + r] += k0 * y0 + k1 * y1
            for c in range(3):   # P ← (I − K H) P
                kf[P + 3 * r + c] -= k0 * r0[c] + k1 * r1[c]
    kf[_KF_T] = t_sample


@kernel
def kalman_predict(kf, t, out):
    """The estimate of the remote sample [p(2), ṗ(2)] at time t (the state is left as it is)."""
    dt = t - kf[_KF_T]
    for i in range(2):
        x = _kf_x(i)
        out[i] = kf[x] + dt * kf[x + 1] + 0.5 * dt * dt * kf[x + 2]
        out[2 + i] = kf[x + 1] + dt * kf[x + 2]


@kernel(inline="always")
def note_sample(sup, kf, par, seq, t_sample, t_now, sample):
    """A valid remote sample (sequence seq, taken at t_sample) became available at t_now."""
    if sup[_LAST_SEQ] >= 0 and seq > sup[_LAST_SEQ] + 1:
        sup[_LOST] += seq - sup[_LAST_SEQ] - 1
    sup[_LAST_SEQ] = seq
    sup[_ARRIVAL] = t_now
    sup[_HELD_T] = t_sample
    kalman_update(kf, par, t_sample, sample)


@kernel
def _enter(sup, t, new, reason, ev):
    ev[0], ev[1], ev[2], ev[3] = 1.0, sup[_STATE], new, reason
    sup[_STATE] = new
    sup[_ENTERED] = t
    if new == SAFE_STOP:
        sup[_STOPS] += 1
        sup[_STOPPED] = 0.0
        sup[_HEALTHY_SINCE] = np.nan


@kernel
def _copy4(src, out):
    """out[0:4] = src (a 4-tuple)."""
    for i in range(4):
        out[i] = src[i]


@kernel(inline="always")
def _limit_toward(sup, rate, period, target, out):
    """Move the reference toward target (positions) at most rate·period; out gets [ref, ref rate]."""
    reached = True
    for i in range(2):
        step = rate[i] * period
        ref = sup[_REF + i]
        d = target[i] - ref
        if d > step:
            d, reached = step, False
        elif d < -step:
            d, reached = -step, False
        sup[_REF + i] = ref + d
        out[i] = ref + d
        out[2 + i] = d / period
    return reached


@kernel(inline="always")
def supervise(sup, kf, par, t, held, own, alive, out, ev):
    """One tick of the monitor at time t. held (4,): the newest delayed sample (what the paper's
    controller would use); own (a pair): the site's own motion in the remote position's units (the
    follower's z_s / k_g: a stop starts from what the robot does, not from the stale command).
    Writes the remote signal the controller uses to out (4,), and to ev
    (4,) [changed, from, to, reason] the transition if there was one. Returns True when the
    adaptation laws may learn (state ok)."""
    ev[0] = 0.0
    # Read once here (the sample and the parameters), so the branches below touch no array but
    # the state vectors and out.
    sample = (held[0], held[1], held[2], held[3])
    rate = (par.rate[0], par.rate[1])
    bridge_after, stop_after, resume_after = par.bridge_after, par.stop_after, par.resume_after
    stop_to_zero, period = par.stop_to_zero != 0.0, par.period
    state = int(sup[_STATE])
    silence = t - sup[_ARRIVAL]
    fresh = silence <= bridge_after
    # Transitions.
    if state == OK or state == BRIDGING:
        if not alive:
            _enter(sup, t, SAFE_STOP, REMOTE_GONE, ev)
        elif silence > stop_after:
            _enter(sup, t, SAFE_STOP, TIMEOUT, ev)
        elif state == OK and not fresh and kf[_KF_INIT] != 0.0:   # nothing to bridge before a first sample
            _enter(sup, t, BRIDGING, SILENCE, ev)
        elif state == BRIDGING and fresh:
            _enter(sup, t, OK, FRESH, ev)
    elif state == SAFE_STOP:
        # Healthy: alive, fresh, and the sample itself recent (not the backlog of a frozen link).
        if alive and fresh and t - sup[_HELD_T] <= par.first_due + stop_after:
            if np.isnan(sup[_HEALTHY_SINCE]):
                sup[_HEALTHY_SINCE] = t
        else:
            sup[_HEALTHY_SINCE] = np.nan
        # A safe stop, once begun, is completed; it is left after recover_after of health only.
        if sup[_STOPPED] != 0.0 and t - sup[_HEALTHY_SINCE] >= par.recover_after:
            _enter(sup, t, RECOVERING, FRESH, ev)
    elif state == RECOVERING:
        if not alive:
            _enter(sup, t, SAFE_STOP, REMOTE_GONE, ev)
        elif silence > stop_after:
            _enter(sup, t, SAFE_STOP, TIMEOUT, ev)
    state = int(sup[_STATE])
    if ev[0] != 0.0 and state == SAFE_STOP and par.stop_from_own != 0.0:
        sup[_REF], sup[_REF + 1] = own[0], own[1]
    # The controller's remote signal. The reference of safe_stop and recovering starts where the
    # signal last was (stored below at every ok or bridging tick), or, for the follower's stop,
    # at the robot's own velocity.
    if state == OK:
        _copy4(sample, out)
    elif state == BRIDGING:
        if kf[_KF_INIT] == 0.0:
            _copy4(sample, out)
        else:
            kalman_predict(kf, sup[_HELD_T] + silence, out)
    elif state == SAFE_STOP:
        target = (0.0, 0.0) if stop_to_zero else (sup[_REF], sup[_REF + 1])
        sup[_STOPPED] = 1.0 if _limit_toward(sup, rate, period, target, out) else 0.0
    else:
        reached = _limit_toward(sup, rate, period, sample, out)   # toward the sample's positions
        out[2], out[3] = sample[2], sample[3]
        if reached and fresh and t - sup[_ENTERED] >= resume_after:
            _enter(sup, t, OK, HEALTHY, ev)
            _copy4(sample, out)
    if state == OK or state == BRIDGING:
        sup[_REF], sup[_REF + 1] = out[0], out[1]   # where a safe stop would start from
    return int(sup[_STATE]) == OK


@kernel
def link_state(sup):
    return sup[_STATE]


@kernel
def lost_count(sup):
    return sup[_LOST]


@kernel
def device_damping(sup, par):
    """The leader's extra damping now: on while the link is down or recovering."""
    s = int(sup[_STATE])
    return par.hold_damping if s == SAFE_STOP or s == RECOVERING else 0.0


@kernel
def brake_gain(sup, par):
    """The follower's braking gain now: on during a safe stop only."""
    return par.brake_gain if int(sup[_STATE]) == SAFE_STOP else 0.0


LINK_COLUMNS = 8   # what record_link writes


@kernel
def record_link(row, at, delay, age, sup, used, due):
    """A site's link columns (teleop/results/trajectory.py LINK_FIELDS) into row[at:at + 8]."""
    row[at] = delay
    row[at + 1] = age
    row[at + 2] = sup[_STATE]
    for i in range(4):
        row[at + 3 + i] = used[i]
    row[at + 7] = due


def event(t: float, site: str, ev: np.ndarray) -> dict:
    """A transition as metrics.json lists it."""
    return {"t": float(t), "site": site, "from": STATES[int(ev[1])], "to": STATES[int(ev[2])],
            "reason": REASONS[int(ev[3])]}


def ordered(events: list[dict]) -> list[dict]:
    """Events by time, the leader's before the follower's within a tick (as the runner steps them)."""
    return sorted(events, key=lambda e: (e["t"], SITES.index(e["site"])))
