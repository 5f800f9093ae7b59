"""The stability conditions (35), the β_m condition and the P+d certificate, with their margins.

From the Lyapunov–Krasovskii analysis (25)-(35), L̇ ≤ 0 when
    α_m > λmax(Λ_m) (T2 + T1/4)              α_s > k_g λmax(Λ_s) (T1 + T2/4)
    β_m > γ_C / α_m
    λmin(δ_m) > η_m W_mM²/4 + ε_mM + τ̄_h      λmin(δ_s) > η_s W_sM²/4 + ε_sM + f̄_e
and for the P+d baseline (SPEC §8, Nuño et al.)
    4 B_m (B_s + λmin M_s) > k_g (T1 + T2)² (K_m Λ_m)(K_s Λ_s),   B = K α + Λ⁻¹.
The paper's schemes differ in their gains (`gains`): A's damping fixed (Table 5); B's
max(α_A, margin × bound); pd B's damping with the networks, δ and β_m off. Every condition is
stated with the gains the scheme runs with.
"""

from dataclasses import dataclass

import numpy as np

from leader_site.manipulator import coriolis_matrix
from teleop.config.scenario import Scenario


@dataclass(frozen=True)
class Condition:
    name: str
    lhs: float
    rhs: float

    @property
    def margin(self) -> float:
        return self.lhs - self.rhs

    @property
    def holds(self) -> bool:
        return self.lhs > self.rhs


def alpha_bounds(sc: Scenario, T1: float, T2: float) -> tuple[float, float]:
    """The right-hand sides of the α conditions of (35)."""
    lam_m = max(sc.leader_control.Lambda_m)
    lam_s = max(sc.follower_control.Lambda_s)
    return lam_m * (T2 + T1 / 4.0), sc.coupling.k_g * lam_s * (T1 + T2 / 4.0)


def damping(sc: Scenario, scheme: str, T1: float, T2: float) -> tuple[float, float]:
    """(α_m, α_s) [s] of a scheme (A, B or pd) at delay bounds (T1, T2)."""
    d = sc.damping
    if scheme == "A":
        return d.alpha_m_A, d.alpha_s_A
    bm, bs = alpha_bounds(sc, T1, T2)
    return max(d.alpha_m_A, d.margin_B * bm), max(d.alpha_s_A, d.margin_B * bs)


@dataclass(frozen=True)
class Gains:
    """The gains of the paper's laws (14), (15) that a scheme (A, B or pd) runs with: the one
    statement of what pd turns off, which teleop/schemes/paper.py builds the laws from and
    `teleop check` states."""

    alpha_m: float                    # s             damping α_m
    alpha_s: float                    # s             damping α_s
    beta_m: float                     # N m s²/rad²   nonlinear damping β_m
    delta_m: tuple[float, float]      # N m           diagonal of δ_m
    delta_s: tuple[float, float]      #               diagonal of δ_s
    networks: bool                    # the FLNN terms act


def gains(sc: Scenario, scheme: str, T1: float, T2: float) -> Gains:
    """The gains of scheme A, B or pd at delay bounds (T1, T2)."""
    alpha_m, alpha_s = damping(sc, scheme, T1, T2)
    if scheme == "pd":   # P+d (SPEC §8, Nuño et al.): B's damping, no networks, δ = 0, β_m = 0
        return Gains(alpha_m, alpha_s, 0.0, (0.0, 0.0), (0.0, 0.0), networks=False)
    lc, fc = sc.leader_control, sc.follower_control
    return Gains(alpha_m, alpha_s, lc.beta_m, tuple(lc.delta_m), tuple(fc.delta_s), networks=True)


def coriolis_bound(sc: Scenario, n: int = 361) -> float:
    """γ_C = sup ‖C(q, q̇)‖₂ / ‖q̇‖ over q2 (C is linear in q̇ and depends on q2 only)."""
    worst = 0.0
    for q2 in np.linspace(-np.pi, np.pi, n):
        for ang in np.linspace(0.0, np.pi, 91):
            qd = np.array([np.cos(ang), np.sin(ang)])
            C = np.array(coriolis_matrix(sc.leader, np.array([0.0, q2]), qd))
            worst = max(worst, float(np.linalg.norm(C, 2)))
    return worst


def tau_h_bound(sc: Scenario) -> tuple[float, str]:
    """τ̄_h, the bound on ‖τ_h‖ the δ_m condition uses, and where it comes from: the script
    source's largest window, or the clamp of the arm model every other source drives through
    (a replay, a device, a plug-in: teleop/operator/hand.py)."""
    if sc.operator.source == "script":
        return float(np.max(np.linalg.norm(sc.windows("operator")[:, 2:], axis=1), initial=0.0)), "the largest window"
    return sc.operator.tau_max_Nm, "the arm model's clamp, [operator] tau_max_Nm"


def conditions(sc: Scenario, scheme: str, T1: float, T2: float) -> list[Condition]:
    """Every condition of (35), the β_m condition and the P+d certificate at (T1, T2), with the
    gains scheme A, B or pd runs with."""
    lc, fc = sc.leader_control, sc.follower_control
    g = gains(sc, scheme, T1, T2)
    alpha_m, alpha_s = g.alpha_m, g.alpha_s
    bm, bs = alpha_bounds(sc, T1, T2)
    tau_h_bar = tau_h_bound(sc)[0]
    f_e_bar = float(np.max(np.linalg.norm(sc.windows("environment")[:, 2:], axis=1), initial=0.0))
    cert = sc.certificate
    B_m = min(k * alpha_m + 1.0 / lam for k, lam in zip(lc.K_m, lc.Lambda_m))
    B_s = min(k * alpha_s + 1.0 / lam for k, lam in zip(fc.K_s, fc.Lambda_s))
    KL_m = max(k * lam for k, lam in zip(lc.K_m, lc.Lambda_m))
    KL_s = max(k * lam for k, lam in zip(fc.K_s, fc.Lambda_s))
    lam_min_Ms = min(sc.follower.m, sc.follower.J)
    return [
        Condition("alpha_m > lmax(L_m)(T2 + T1/4)", alpha_m, bm),
        Condition("alpha_s > k_g lmax(L_s)(T1 + T2/4)", alpha_s, bs),
        Condition("beta_m > gamma_C / alpha_m", g.beta_m, coriolis_bound(sc) / alpha_m),
        Condition("lmin(delta_m) > eta_m W_mM^2/4 + eps_mM + tau_h_bar", min(g.delta_m),
                  lc.eta_m * cert.W_mM ** 2 / 4 + cert.eps_mM + tau_h_bar),
        Condition("lmin(delta_s) > eta_s W_sM^2/4 + eps_sM + f_e_bar", min(g.delta_s),
                  fc.eta_s * cert.W_sM ** 2 / 4 + cert.eps_sM + f_e_bar),
        Condition("P+d: 4 B_m (B_s + lmin M_s) > k_g (T1+T2)^2 (K_m L_m)(K_s L_s)",
                  4 * B_m * (B_s + lam_min_Ms), sc.coupling.k_g * (T1 + T2) ** 2 * KL_m * KL_s),
    ]


def format_table(sc: Scenario, cases: list[str], schemes: list[str]) -> str:
    """The `teleop check` table: one row per case, scheme and condition."""
    lines = [f"{'case':<11}{'scheme':<7}{'T1':>6}{'T2':>6}{'a_m':>8}{'a_s':>8}  {'condition':<58}{'lhs':>10}{'rhs':>10}{'margin':>11}  ok"]
    for case in cases:
        T1, T2 = sc.bounds(case)
        for scheme in schemes:
            a_m, a_s = damping(sc, scheme, T1, T2)
            for c in conditions(sc, scheme, T1, T2):
                lines.append(f"{case:<11}{scheme:<7}{T1:>6.3g}{T2:>6.3g}{a_m:>8.4g}{a_s:>8.4g}  {c.name:<58}"
                             f"{c.lhs:>10.4g}{c.rhs:>10.4g}{c.margin:>+11.4g}  {'yes' if c.holds else 'NO'}")
    bound, where = tau_h_bound(sc)
    lines.append(f"tau_h_bar = {bound:.4g} N m: operator source '{sc.operator.source}', {where}; every source but "
                 f"the script (a replay, a device, a plug-in) guarantees ||tau_h|| <= {sc.operator.tau_max_Nm:.4g} N m "
                 "(the arm model's clamp).")
    lines.append("The δ conditions are sufficient only, with the assumed bounds of [certificate]; "
                 "the paper's δ are far lower because the networks compensate (§3).")
    if "pd" in schemes:
        lines.append("pd runs with β_m = 0, δ_m = δ_s = 0 and no networks: the β_m and δ conditions of (35) do not "
                     "hold for it; the P+d row is its certificate.")
    return "\n".join(lines)
