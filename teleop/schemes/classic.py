"""Two classic delayed-teleoperation schemes, adapted to this position-to-velocity testbed.

Both keep the P+d baseline's gains and local damping (SPEC §8; pd's damping α from (35) at the
case's bounds): what differs is only how the delayed channel is treated, so the comparison
(docs/schemes.md) isolates that. The leader's position scaled by k_g is the follower's velocity
command, so each site's channel port has a flow (leader: v_m = k_g q_m; follower: the command it
tracks, v_ch) and an effort (the force the channel carries, in the follower's units, N and N m);
the leader feels the returned force scaled by κ = K_m Λ_m / (K_s Λ_s) (so its stiffness equals
P+d's K_m Λ_m on z_s − k_g q_m), plus P+d's damping B_m = K_m α_m + Λ_m⁻¹; the follower tracks
its command with P+d's K = K_s Λ_s and damping B_s = K_s α_s + Λ_s⁻¹ on ż_s, per axis.

wave  Wave variables (Niemeyer & Slotine, "Stable adaptive teleoperation", IEEE J. Oceanic Eng.
      16(1), 1991; "Telemanipulation with time delays", IJRR 23(9), 2004). The channel carries
      u_m = (b v_m + F_m)/√(2b) forward and v_s = (b v_sd − F_s)/√(2b) back instead of the
      states; with the leader's flow v_m = k_g q_m and F_m = b v_m − √(2b) v̄_m, the follower's
      F_s = K (v_sd − z_s), v_sd = (√(2b) ū_s − F_s)/b. Each received wave passes a first-order
      wave filter (N&S 2004 §4; a low-pass of gain ≤ 1 is passive), ū, v̄. Under a constant
      delay the channel then stores ½∫u² + ½∫v² ≥ 0: passive for any b > 0.
tdpa  Time-domain passivity (Ryu, Kim, Hannaford, "Stable teleoperation with time-domain
      passivity control", IEEE T-RA 20(2), 2004; two-port form for delayed channels: Ryu,
      Artigas, Preusche, "A passive bilateral control scheme for a teleoperator with
      time-varying communication delay", Mechatronics 20(7), 2010; for velocity-velocity
      (position-position) couplings: Artigas et al., "Time domain passivity control for
      position-position teleoperation architectures", Presence 19(5), 2010). The channel
      carries P+d's states (k_g q_m forward, z_s back) and each site's energy in (the body's
      energy field); each port's effort is its local coupling force, f = K (v_m − z_s(t − d1))
      at the leader, F = K (v_ch − z_s) at the follower. (A velocity-force form, the follower's
      force fed back, starves: the follower may only spend energy the leader sent, and the
      leader sends energy only when it feels the follower's force.) The observer W at each site (teleop/link/
      exchange.py) is the far port's energy in less this port's energy out; when this tick's
      output would make it negative, the controller dissipates exactly the deficit: at the
      follower (the channel's admittance port) in series, withholding part of the command
      (tdpa_follower_law); at the leader (its impedance port) in parallel, f_ch = f + α v_m
      (α ≥ 0). `pc = 0` observes only.
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from teleop.config import stability
from teleop.kernels.body import OBSERVED, WAVE
from teleop.kernels.jit import kernel
from teleop.schemes.interface import Scheme, SchemeSetup, SiteLaw


@dataclass(frozen=True)
class WaveParams:
    b: tuple[float, float]   # wave impedance per axis [N s/m, N m s/rad]
    filter_hz: float         # Hz  cutoff of the first-order wave filter on each received wave


@dataclass(frozen=True)
class TdpaParams:
    pc: float                # 1: the passivity controllers act; 0: the observers only (uncompensated)
    min_port: float          # below this |flow|² or |effort|² the controller does not divide by it


class WaveLeader(NamedTuple):
    k_g: float
    b: np.ndarray            # (2,)
    kappa: np.ndarray        # (2,) N m per N (per N m): leader torque per unit of returned force
    B: np.ndarray            # (2,) N m s/rad local damping
    lam: float               # rad/s filter cutoff


class WaveFollower(NamedTuple):
    k_g: float
    b: np.ndarray
    K: np.ndarray            # (2,) velocity loop gain K_s Λ_s
    B: np.ndarray            # (2,) damping on ż_s
    gamma_s: float           # s  observer constant (12)
    lam: float


class TdpaLeader(NamedTuple):
    k_g: float
    K: np.ndarray            # (2,) K_s Λ_s: the coupling force per unit of velocity error
    kappa: np.ndarray
    B: np.ndarray
    pc: float
    period: float            # s  the exchange period: the observer's sample time
    min_port: float


class TdpaFollower(NamedTuple):
    k_g: float
    K: np.ndarray
    B: np.ndarray
    gamma_s: float
    pc: float
    period: float
    min_port: float


@kernel(inline="always")
def _filter(c, i, x, lam, h):
    """One step h of the wave filter ẏ = λ (x − y) on c[i] (exact for x held over the step)."""
    c[i] += (1.0 - np.exp(-lam * h)) * (x - c[i])


@kernel(inline="always")
def wave_leader_law(p, c, q, qd, remote, t, h, adapt, signals, first):
    """c = [v̄_m (2)], the filtered returning wave. Contract: leader_site/site.py."""
    F = (0.0, 0.0)
    u = (0.0, 0.0)
    tau = (0.0, 0.0)
    for i in range(2):
        v = p.k_g * q[i]                                  # the port's flow, the velocity command
        r = np.sqrt(2.0 * p.b[i])
        Fi = p.b[i] * v - r * c[i]                        # F_m = b v_m − √(2b) v̄_m
        ui = r * v - c[i]                                 # u_m = (b v_m + F_m)/√(2b)
        if i == 0:
            F, u, tau = (Fi, 0.0), (ui, 0.0), (-p.kappa[0] * Fi - p.B[0] * qd[0], 0.0)
        else:
            F, u, tau = (F[0], Fi), (u[0], ui), (tau[0], -p.kappa[1] * Fi - p.B[1] * qd[1])
    if first:
        signals[0], signals[1] = c[0], c[1]
    _filter(c, 0, remote[WAVE], p.lam, h)
    _filter(c, 1, remote[WAVE + 1], p.lam, h)
    return tau, (p.B[0], p.B[1]), F, u


@kernel(inline="always")
def wave_follower_law(p, c, pp, s, z_s, zd_s, remote, t, h, adapt, signals, first):
    """c = [ū_s (2)], the filtered arriving wave. Contract: follower_site/site.py."""
    v_sd = (0.0, 0.0)
    F = (0.0, 0.0)
    w = (0.0, 0.0)
    for i in range(2):
        r = np.sqrt(2.0 * p.b[i])
        vi = (r * c[i] + p.K[i] * z_s[i]) / (p.b[i] + p.K[i])   # v_sd = (√(2b) ū_s − F_s)/b, F_s = K (v_sd − z_s)
        Fi = p.K[i] * (vi - z_s[i])
        wi = c[i] - Fi * np.sqrt(2.0 / p.b[i])                 # v_s = (b v_sd − F_s)/√(2b)
        if i == 0:
            v_sd, F, w = (vi, 0.0), (Fi, 0.0), (wi, 0.0)
        else:
            v_sd, F, w = (v_sd[0], vi), (F[0], Fi), (w[0], wi)
    u = (F[0] - p.B[0] * zd_s[0], F[1] - p.B[1] * zd_s[1])
    if first:
        signals[0], signals[1] = c[0], c[1]
    _filter(c, 0, remote[WAVE], p.lam, h)
    _filter(c, 1, remote[WAVE + 1], p.lam, h)
    # F_s depends on z_s only: −∂u/∂v_s is the damping's, through ż_s = (v_s − z_s)/γ.
    return u, (p.B[0] / p.gamma_s, p.B[1] / p.gamma_s), v_sd, F, w


@kernel(inline="always")
def tdpa_leader_law(p, c, q, qd, remote, t, h, adapt, signals, first):
    """P+d's coupling with the leader's passivity controller. Contract: leader_site/site.py.
    The port's effort is the coupling force f = K (v_m − z_s(t − d1)) in the follower's units
    (the leader feels −κ f = K_m Λ_m (z_s(t − d1) − k_g q_m), P+d's stiffness term)."""
    v = (p.k_g * q[0], p.k_g * q[1])
    f = (p.K[0] * (v[0] - remote[0]), p.K[1] * (v[1] - remote[1]))
    W = remote[OBSERVED]
    out = -(f[0] * v[0] + f[1] * v[1]) * p.period        # energy this tick would let out at this port
    vv = v[0] * v[0] + v[1] * v[1]
    alpha = 0.0
    if p.pc != 0.0 and out > W and vv > p.min_port:
        alpha = (out - W) / (p.period * vv)             # dissipate the deficit: f_ch · v = −W / period
    f_ch = (f[0] + alpha * v[0], f[1] + alpha * v[1])
    tau = (-p.kappa[0] * f_ch[0] - p.B[0] * qd[0], -p.kappa[1] * f_ch[1] - p.B[1] * qd[1])
    if first:
        signals[0] = alpha
    return tau, (p.B[0], p.B[1]), f_ch, (0.0, 0.0)


@kernel(inline="always")
def tdpa_follower_law(p, c, pp, s, z_s, zd_s, remote, t, h, adapt, signals, first):
    """Velocity tracking with the follower's passivity controller. Contract: follower_site/site.py.

    The series controller withholds a share 1 − σ of the command's pull: v_ch = z_s + σ (v − z_s),
    so the coupling force is F = K (v_ch − z_s) = σ F_0 and the energy let out this tick is
    period·F·v_ch = period·(σ F_0·z_s + σ² F_0·(v − z_s)), a quadratic in σ. σ is the largest in
    [0, 1] keeping it ≤ W (the observer stays ≥ 0), or the least-output σ when none does. This is
    Ryu et al.'s condition E_out ≤ E_in(t − d) solved exactly for this P loop (they solve it with
    the last measured force, which this loop's own force makes unstable: F depends on v_ch)."""
    v = (p.k_g * remote[0], p.k_g * remote[1])           # the command k_g q_m(t − d2)
    e = (v[0] - z_s[0], v[1] - z_s[1])
    lin = (p.K[0] * e[0] * z_s[0] + p.K[1] * e[1] * z_s[1]) * p.period   # energy out = lin σ + quad σ²
    quad = (p.K[0] * e[0] * e[0] + p.K[1] * e[1] * e[1]) * p.period
    W = remote[OBSERVED]
    sigma = 1.0
    if p.pc != 0.0 and lin + quad > W:
        sigma = _largest_root_below(quad, lin, W, p.min_port)
    v_ch = (z_s[0] + sigma * e[0], z_s[1] + sigma * e[1])
    F = (sigma * p.K[0] * e[0], sigma * p.K[1] * e[1])
    u = (F[0] - p.B[0] * zd_s[0], F[1] - p.B[1] * zd_s[1])
    if first:
        signals[0] = 1.0 - sigma
    return u, (p.B[0] / p.gamma_s, p.B[1] / p.gamma_s), v_ch, F, (0.0, 0.0)


@kernel(inline="always")
def _largest_root_below(a, b, W, tiny):
    """The largest σ in [0, 1] with a σ² + b σ ≤ W (a ≥ 0), given that σ = 1 exceeds it; if
    no σ does, the σ of least a σ² + b σ in [0, 1]."""
    if a > tiny:
        disc = b * b + 4.0 * a * W
        if disc >= 0.0:
            root = (-b + np.sqrt(disc)) / (2.0 * a)
            if root >= 0.0:
                return min(root, 1.0)
        return min(max(-b / (2.0 * a), 0.0), 1.0)
    if b > tiny:
        return min(max(W / b, 0.0), 1.0)
    return 0.0 if b > 0.0 else 1.0


def _pd_gains(rs):
    """P+d's stiffness and damping at the run's bounds, per axis: (K_m Λ_m, B_m, K_s Λ_s, B_s)."""
    sc, lc, fc = rs.scenario, rs.scenario.leader_control, rs.scenario.follower_control
    alpha_m, alpha_s = stability.damping(sc, "pd", *rs.bounds)
    K_m, L_m, K_s, L_s = (np.array(x) for x in (lc.K_m, lc.Lambda_m, fc.K_s, fc.Lambda_s))
    return K_m * L_m, K_m * alpha_m + 1.0 / L_m, K_s * L_s, K_s * alpha_s + 1.0 / L_s


def _wave(rs, par: WaveParams) -> SchemeSetup:
    b = np.array(par.b)
    if not (np.all(b > 0) and par.filter_hz > 0):
        from teleop.config.scenario import ScenarioError

        raise ScenarioError(f"{rs.scenario.source}: [schemes.wave] needs b > 0 and filter_hz > 0")
    KL_m, B_m, KL_s, B_s = _pd_gains(rs)
    sc = rs.scenario
    lam = 2.0 * np.pi * par.filter_hz
    return SchemeSetup(WaveLeader(sc.coupling.k_g, b, KL_m / b, B_m, lam),
                       WaveFollower(sc.coupling.k_g, b, KL_s, B_s, sc.follower_control.gamma_s, lam),
                       np.zeros(2), np.zeros(2))


def _tdpa(rs, par: TdpaParams) -> SchemeSetup:
    KL_m, B_m, KL_s, B_s = _pd_gains(rs)
    sc, period = rs.scenario, rs.period_ns * 1e-9
    return SchemeSetup(TdpaLeader(sc.coupling.k_g, KL_s, KL_m / KL_s, B_m, par.pc, period, par.min_port),
                       TdpaFollower(sc.coupling.k_g, KL_s, B_s, sc.follower_control.gamma_s, par.pc, period,
                                    par.min_port),
                       np.zeros(0), np.zeros(0))


WAVE_SCHEME = Scheme("wave", "wave variables with wave filter (Niemeyer & Slotine), P+d's gains",
                     SiteLaw(wave_leader_law, (("wave_in_m", 2),)), SiteLaw(wave_follower_law, (("wave_in_s", 2),)),
                     _wave, params=WaveParams, table="wave",
                     reference="Niemeyer & Slotine 1991 (IEEE JOE 16(1)), 2004 (IJRR 23(9))")
TDPA_SCHEME = Scheme("tdpa", "time-domain passivity, two-port PO/PC (Ryu & Hannaford), P+d's gains",
                     SiteLaw(tdpa_leader_law, (("alpha_pc", 1),)), SiteLaw(tdpa_follower_law, (("withheld_pc", 1),)),
                     _tdpa, params=TdpaParams, table="tdpa",
                     reference="Ryu, Kim & Hannaford 2004 (IEEE T-RA 20(2)); Ryu, Artigas & Preusche 2010 "
                               "(Mechatronics 20(7))")
